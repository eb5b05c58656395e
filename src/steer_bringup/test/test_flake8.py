# Linters as tests, as in ros2/examples (ament_flake8 with its default configuration), with
# one change: flake8 checks the files in this process (jobs = 1) instead of a forked process
# pool.  pytest runs this after the rclpy tests in the same process, and a fork of a process
# with DDS threads can deadlock in the child (seen once: the pool's workers hung for 2 h).
import os

import ament_flake8
from ament_flake8.main import main_with_errors
import pytest

PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.linter
def test_flake8(tmp_path):
    ament_config = os.path.join(os.path.dirname(ament_flake8.__file__), 'configuration',
                                'ament_flake8.ini')
    with open(ament_config) as handle:
        config = handle.read()
    serial = tmp_path / 'ament_flake8_serial.ini'
    serial.write_text(config.rstrip('\n') + '\njobs = 1\n')
    rc, errors = main_with_errors(argv=['--config', str(serial), PACKAGE])
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)
