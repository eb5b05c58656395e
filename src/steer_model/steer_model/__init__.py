"""steer_model: the human-like cybernetic two-point steering model.

A numpy/scipy implementation of the driver-vehicle model of G. Xin,
"Model-Based Individualization of Human-Like Steering Controllers" (TU Delft
MSc thesis, 2016): single-track vehicle, steering column, two-point visual
driver with lead-lag compensation, processing delay and neuromuscular
system.  No ROS import.  See ``docs/model.md`` for the equations.
"""

# first: OpenMP's wait policy must be set before a numba kernel starts its threads
from . import openmp  # noqa: F401,I100
from .io import (SIGNAL_COLUMNS, InputDataError, SignalTable, read_signal_csv,
                 resample_uniform, write_signal_csv)
from .parameters import (COMBINATION_NAMES, FULL_PARAMETER_NAMES, SIMPLIFIED_PARAMETER_NAMES,
                         T_N_DEFAULT, VehicleParameters, as_parameter_array,
                         identifiable_combinations, parameter_names, parse_parameter_string,
                         thesis_tables, validate_driver_parameters)
from .profiles import (DriverSpec, driver_names, get_driver, parse_driver,
                       simulator_profile_names)
from .scenarios import Scenario, make_scenario, scenario_names
from .simulate import DiscreteStepper, discretize, lsim, simulate, sum_squared_error
from .stability import UnstableModelError, is_stable, max_real_eigenvalue, require_stable
from .statespace import (CLOSED_INPUTS, CLOSED_OUTPUTS, IDENT_INPUTS, OUTPUTS,
                         SIMPLIFIED_NMS_REFERENCE, StateSpace, build_system,
                         closed_loop_system, identification_system, to_full_parameters)

__all__ = [
    'SIGNAL_COLUMNS', 'InputDataError', 'SignalTable', 'read_signal_csv', 'resample_uniform',
    'write_signal_csv',
    'COMBINATION_NAMES', 'identifiable_combinations', 'FULL_PARAMETER_NAMES',
    'SIMPLIFIED_PARAMETER_NAMES', 'T_N_DEFAULT', 'VehicleParameters',
    'as_parameter_array', 'parameter_names', 'parse_parameter_string', 'thesis_tables',
    'validate_driver_parameters',
    'DriverSpec', 'driver_names', 'get_driver', 'parse_driver', 'simulator_profile_names',
    'Scenario', 'make_scenario', 'scenario_names',
    'DiscreteStepper', 'discretize', 'lsim', 'simulate', 'sum_squared_error',
    'UnstableModelError', 'is_stable', 'max_real_eigenvalue', 'require_stable',
    'CLOSED_INPUTS', 'CLOSED_OUTPUTS', 'IDENT_INPUTS', 'OUTPUTS', 'SIMPLIFIED_NMS_REFERENCE',
    'StateSpace', 'build_system', 'closed_loop_system', 'identification_system',
    'to_full_parameters',
]
