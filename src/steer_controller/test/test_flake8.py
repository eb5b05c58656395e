# Linters as tests, as in ros2/examples (ament_flake8 with its default configuration).
import os

import pytest
from ament_flake8.main import main_with_errors

PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=[PACKAGE])
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)
