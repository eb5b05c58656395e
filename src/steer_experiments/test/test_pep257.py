# Docstring style as a test (ament_pep257 with the numpydoc convention).
import os

import pytest
from ament_pep257.main import main

PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.linter
def test_pep257():
    rc = main(argv=['--convention', 'numpy', '--add-ignore', 'D100', 'D105', 'D401',
                    '--exclude', os.path.join(PACKAGE, 'test'), '--', PACKAGE])
    assert rc == 0, 'Found docstring style errors'
