"""Fleet-scale fitting: many drives, one Parquet table of driver profiles (ROS-free).

The pieces of ``steer-fleet`` (:mod:`steer_fleet.fleet_cli`) that do not
depend on the command line:

* **Inputs** -- :func:`discover_inputs` finds the CSV files, rosbag2
  directories and ``.mcap`` files below the paths given (the formats of
  :data:`steer_estimator.cli.INPUT_LOADERS`); :func:`content_hash` is the
  SHA-256 of an input's bytes (every file of a bag directory);
  :func:`driver_id` names the driver of an input.
* **Tasks** -- :class:`FitTask` is what one input asks for (settings,
  windows); :func:`plan_tasks` compares the inputs with an existing table
  and keeps those whose content or fit configuration is new or changed.
  The functions that run on the Dask workers (:func:`fit_input`,
  :func:`load_prepared`, :func:`plan_windows`, :func:`fit_window`) read the
  input with :func:`steer_estimator.cli.load_input`, fit with
  :func:`steer_estimator.estimation.estimate` and return rows; they never
  raise for a bad input (the row carries the ``error``).
* **Rows** -- :func:`flatten_document` turns the JSON document of
  ``steer-fit --json`` (:func:`steer_estimator.cli._document`) into one flat
  row; known keys are flattened generically, so keys a newer engine adds
  (``method``, ``vaf_closed_loop``, whiteness summaries, ...) become columns
  without a change here.
* **Table** -- :data:`TABLE_SCHEMA` is the fixed, nullable pyarrow schema
  (columns of newer keys follow it); :func:`rows_to_table`,
  :func:`read_table`, :func:`merge_tables`, :func:`write_table` (atomic:
  a temporary file in the same directory, fsynced, then :func:`os.replace`;
  a kill at any moment leaves the previous table or the new one, whole).
* **Scheduling** -- :func:`run_fleet` submits the tasks to a
  ``distributed.Client`` and collects the rows as they finish.
* **Population view** -- :func:`summarize` (per-driver medians, spread and
  drift of the identifiable quantities, and each driver's pooled profile
  over the drives, :func:`pooled_estimate`), :func:`drivers_table` and
  :func:`plot_summary`.

Units are SI as in the engine: times [s], gains in the model's units (see
:mod:`steer_model.parameters`), VAF [%].
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import hashlib
import json
import math
import os
import re
import sys
import time
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import pyarrow as pa
from steer_model.io import InputDataError, fsync_directory
from steer_model.parameters import COMBINATION_NAMES, FULL_PARAMETER_NAMES

from steer_estimator.estimation import FitSettings

__all__ = [
    'SCHEMA_VERSION',
    'DRIVER_ID_SOURCES',
    'IDENTIFIABLE_QUANTITIES',
    'TABLE_SCHEMA',
    'FleetInput',
    'FitTask',
    'input_suffixes',
    'discover_inputs',
    'content_hash',
    'config_hash',
    'driver_id',
    'recorded_at',
    'window_bounds',
    'flatten_document',
    'error_row',
    'fit_input',
    'load_prepared',
    'plan_windows',
    'fit_window',
    'rows_to_table',
    'conform_table',
    'read_table',
    'merge_tables',
    'write_table',
    'plan_tasks',
    'run_fleet',
    'DriverSummary',
    'pooled_estimate',
    'summarize',
    'drivers_table',
    'format_summary',
    'plot_summary',
]

#: Version of the table layout, stored in the Parquet file's metadata.
SCHEMA_VERSION = '1'

#: ``--driver-id-from`` choices (see :func:`driver_id`).
DRIVER_ID_SOURCES = ('parent', 'stem', 'topic')

#: What the data can tell at constant speed (full model): the combinations
#: ``G*K_p``, ``G*K_c`` [N m/rad] and ``K_t`` [N m/rad], and the time
#: constants ``T_I``, ``T_L`` [s].  The population view summarizes these.
IDENTIFIABLE_QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')

#: Metadata key of the schema version in the Parquet file.
_SCHEMA_KEY = b'steer.fleet.schema_version'

# Top-level keys of the steer-fit document that are not columns (large or
# nested; the row keeps their summaries instead).
_IGNORED_KEYS = frozenset((
    'input', 'parameter_names', 'parameters', 'std', 'combinations', 'covariance',
    'correlation', 'identifiability', 'excitation', 'truth', 'euclidean_distance',
    'relative_error', 'combination_relative_error', 'ga', 'lm', 'lm_screening',
    'basin_check', 'initial_state', 'repetitions', 'settings', 'unidentifiable', 'weak',
    'determined', 'speed_range', 'sensors', 'observer_growth', 'input_noise'))


def _schema() -> pa.Schema:
    string, f64, i64, flag = pa.string(), pa.float64(), pa.int64(), pa.bool_()
    stamp = pa.timestamp('us', tz='UTC')
    fields = [
        ('input', string), ('input_format', string), ('content_hash', string),
        ('config_hash', string), ('driver_id', string), ('window_index', i64),
        ('window_start', f64), ('window_end', f64), ('recorded_at', stamp),
        ('method', string), ('model', string), ('output', string), ('fit_kind', string),
        ('initial_state_mode', string),
    ]
    for name in FULL_PARAMETER_NAMES:
        fields += [(name, f64), (f'{name}_std', f64)]
    for name in COMBINATION_NAMES:
        if name not in FULL_PARAMETER_NAMES:
            fields += [(name, f64), (f'{name}_std', f64)]
    fields += [('unidentifiable', string), ('weak', string), ('determined', string)]
    fields += [('vehicle', string), ('reference_speed', f64), ('speed_min', f64),
               ('speed_max', f64), ('excluded_samples', i64), ('sensors', string),
               ('observer_growth_max', f64), ('input_noise_curvature', f64),
               ('input_noise_wheel_angle', f64), ('input_noise_speed', f64)]
    for output in ('torque', 'wheel_angle'):
        fields.append((f'vaf_{output}', f64))
    for signal in ('torque', 'wheel_angle', 'lateral_error'):
        fields.append((f'vaf_closed_loop_{signal}', f64))
    for output in ('torque', 'wheel_angle'):
        for leaf in ('std_inflation', 'effective_samples', 'correlation_samples'):
            fields.append((f'residual_whiteness_{output}_{leaf}', f64))
        fields.append((f'residual_variance_{output}', f64))
    fields += [('std_inflation', f64), ('refusal', string)]
    for leaf, kind in (('white', flag), ('p_value', f64), ('q_statistic', f64),
                       ('degrees_of_freedom', i64), ('lags', i64),
                       ('max_abs_autocorrelation', f64), ('bound', f64),
                       ('std_inflation', f64), ('effective_samples', f64),
                       ('correlation_samples', f64)):
        fields.append((f'whiteness_{leaf}', kind))
    fields += [('noise_model_kind', string), ('noise_model_order', i64),
               ('noise_model_innovation_variance', f64)]
    fields += [
        ('cost', f64), ('stable', flag), ('max_real_eigenvalue', f64), ('excitation_ok', flag),
        ('n_samples', i64), ('dt', f64), ('duration', f64), ('seed', i64),
        ('repetitions', i64), ('best_repetition', i64), ('resampled', string),
        ('input_note', string),
        ('wall_time', f64), ('wall_time_fit', f64), ('task_wall_time', f64), ('worker', string),
        ('fitted_at', stamp), ('error', string),
    ]
    return pa.schema([pa.field(name, kind, nullable=True) for name, kind in fields])


#: The fixed columns of a fleet table, all nullable (see the package README
#: for each column's meaning and unit).  Columns of document keys outside it
#: (from a newer engine) follow it, sorted.
TABLE_SCHEMA = _schema()


# ---------------------------------------------------------------------------- inputs

@dataclasses.dataclass(frozen=True)
class FleetInput:
    """One input found by :func:`discover_inputs`.

    Attributes
    ----------
    path : str
        Absolute path (a file, or a rosbag2 directory).
    input_format : str
        ``'csv'``, ``'mcap'`` (a bare ``.mcap`` file), ``'bag'`` (a rosbag2
        directory) or the suffix of another registered loader.
    """

    path: str
    input_format: str


def input_suffixes() -> Tuple[str, ...]:
    """File suffixes that are inputs: those of :data:`steer_estimator.cli.INPUT_LOADERS`."""
    from steer_estimator.cli import INPUT_LOADERS
    return tuple(sorted(k for k in INPUT_LOADERS if k.startswith('.')))


def _format_of(path: str) -> str:
    if os.path.isdir(path):
        return 'bag'
    return os.path.splitext(path)[1].lower().lstrip('.') or 'file'


def _is_bag_directory(path: str) -> bool:
    return os.path.isfile(os.path.join(path, 'metadata.yaml'))


def discover_inputs(paths: Iterable, suffixes: Optional[Sequence[str]] = None
                    ) -> List[FleetInput]:
    """Find the inputs below ``paths``.

    A file given explicitly is an input whatever its suffix (an unsupported
    one becomes a row with its error).  A rosbag2 directory (one holding
    ``metadata.yaml``) is one input.  Any other directory is searched
    recursively for files with one of ``suffixes`` and for rosbag2
    directories (not descending into those); names starting with ``.`` are
    skipped (temporary files of writers).

    Parameters
    ----------
    paths : iterable of path-like
    suffixes : sequence of str, optional
        Lower-case suffixes with the dot; default :func:`input_suffixes`.

    Returns
    -------
    list of FleetInput
        Sorted by path, without duplicates.

    Raises
    ------
    InputDataError
        A path that does not exist.
    """
    suffixes = tuple(s.lower() for s in (suffixes or input_suffixes()))
    found: Dict[str, FleetInput] = {}

    def add(path):
        path = os.path.abspath(path)
        found.setdefault(path, FleetInput(path, _format_of(path)))

    for given in paths:
        given = os.fspath(given)
        if not os.path.exists(given):
            raise InputDataError(f'{given}: no such file or directory')
        if not os.path.isdir(given) or _is_bag_directory(given):
            add(given)
            continue
        for directory, subdirectories, files in os.walk(given):
            subdirectories.sort()
            keep = []
            for name in subdirectories:
                if name.startswith('.'):
                    continue
                full = os.path.join(directory, name)
                if _is_bag_directory(full):
                    add(full)
                else:
                    keep.append(name)
            subdirectories[:] = keep
            for name in sorted(files):
                if not name.startswith('.') and os.path.splitext(name)[1].lower() in suffixes:
                    add(os.path.join(directory, name))
    return [found[k] for k in sorted(found)]


def content_hash(path, chunk_size: int = 1 << 20) -> str:
    """SHA-256 (hex) of an input's content.

    A file's bytes; for a directory, every file below it (sorted relative
    paths, each path and its bytes), so a changed ``.mcap`` or
    ``metadata.yaml`` changes the hash.  Names starting with ``.`` are left
    out.  ``OSError`` if it cannot be read.
    """
    path = os.fspath(path)
    digest = hashlib.sha256()

    def feed(file_path):
        with open(file_path, 'rb') as handle:
            for block in iter(lambda: handle.read(chunk_size), b''):
                digest.update(block)

    if not os.path.isdir(path):
        feed(path)
        return digest.hexdigest()
    for directory, subdirectories, files in os.walk(path):
        subdirectories[:] = sorted(d for d in subdirectories if not d.startswith('.'))
        for name in sorted(files):
            if name.startswith('.'):
                continue
            full = os.path.join(directory, name)
            relative = os.path.relpath(full, path).replace(os.sep, '/')
            digest.update(f'\0{relative}\0{os.path.getsize(full)}\0'.encode())
            feed(full)
    return digest.hexdigest()


def config_hash(config: Mapping) -> str:
    """Short SHA-256 (16 hex digits) of a fit configuration (JSON, sorted keys)."""
    text = json.dumps(config, sort_keys=True, separators=(',', ':'), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_NAMESPACE_SUFFIX = '/steering/torque'


def _file_signature(path: str) -> tuple:
    """(name, size, mtime) of a file or of every file of a directory: changes with its bytes."""
    try:
        if os.path.isdir(path):
            return tuple((e.name, e.stat().st_size, e.stat().st_mtime_ns)
                         for e in sorted(os.scandir(path), key=lambda e: e.name)
                         if e.is_file())
        stat = os.stat(path)
        return ((os.path.basename(path), stat.st_size, stat.st_mtime_ns),)
    except OSError:
        return ()


@functools.lru_cache(maxsize=256)
def _cached_bag_info(path: str, signature: tuple):
    from steer_common.bags import bag_info     # rosbags, not ROS; only for bag inputs
    return bag_info(path)


def _bag_info(path: str):
    """:func:`steer_common.bags.bag_info`, opened once for driver_id and recorded_at."""
    return _cached_bag_info(os.path.abspath(path), _file_signature(path))


def _topic_driver_id(path: str, topics: Optional[Mapping[str, str]]) -> Optional[str]:
    info = _bag_info(path)
    for key in ('steer.driver_id', 'driver_id', 'steer.driver'):
        value = (info.custom_data.get(key) or '').strip()
        if value:
            return value
    wanted = (topics or {}).get('torque', _NAMESPACE_SUFFIX)
    candidates = [wanted] if wanted != _NAMESPACE_SUFFIX else []
    candidates += [name for name in info.topics if name.endswith(_NAMESPACE_SUFFIX)]
    for name in candidates:
        if name.endswith(_NAMESPACE_SUFFIX):
            namespace = name[:-len(_NAMESPACE_SUFFIX)].strip('/')
            if namespace:
                return namespace
    return None


def driver_id(path, source: str = 'parent', topics: Optional[Mapping[str, str]] = None
              ) -> Tuple[str, Optional[str]]:
    """Name the driver of an input.

    Parameters
    ----------
    path : path-like
        The input (file or bag directory).
    source : {'parent', 'stem', 'topic'}
        ``'parent'``: the name of the directory holding the input
        (``fleet/driver_07/drive_3.csv`` -> ``driver_07``).  ``'stem'``: the
        input's name without suffix (``driver_07.mcap`` -> ``driver_07``).
        ``'topic'``: from the bag's metadata -- the ``custom_data`` key
        ``steer.driver_id`` (or ``driver_id``, or ``steer.driver``, the
        driver that ``steer-record`` and the simulator write), else the
        namespace of the torque topic (``/car_7/steering/torque`` ->
        ``car_7``); when a bag has neither, and for CSV files (which carry no
        metadata), the parent directory's name is used with a note.
    topics : mapping, optional
        The ``--topic`` overrides (a renamed torque topic is the first place
        to look for a namespace).

    Returns
    -------
    (str, str or None)
        The driver id and a note saying what fallback was used (``None``).
    """
    if source not in DRIVER_ID_SOURCES:
        raise ValueError(f'driver id source must be one of {", ".join(DRIVER_ID_SOURCES)}, '
                         f'got {source!r}')
    path = os.path.abspath(os.fspath(path))
    parent = os.path.basename(os.path.dirname(path)) or '/'
    if source == 'parent':
        return parent, None
    if source == 'stem':
        name = os.path.basename(path)
        return (name if os.path.isdir(path) else os.path.splitext(name)[0]), None
    if os.path.isdir(path) or path.lower().endswith('.mcap'):
        try:
            found = _topic_driver_id(path, topics)
        except (InputDataError, OSError, ValueError) as error:
            return parent, (f'driver id: cannot read the bag metadata ({_one_line(error)}); '
                            f'using the parent directory name {parent!r}')
        if found:
            return found, None
        return parent, ('driver id: the bag has no steer.driver_id / steer.driver in its '
                        'custom_data and no namespace on its topics; using the parent '
                        f'directory name {parent!r}')
    return parent, (f'driver id: a {_format_of(path)} file carries no topic metadata; using '
                    f'the parent directory name {parent!r}')


def recorded_at(path) -> Optional[datetime.datetime]:
    """Start of the recording (UTC) for a bag, ``None`` for other inputs or unreadable bags."""
    path = os.fspath(path)
    if not (os.path.isdir(path) or path.lower().endswith('.mcap')):
        return None
    try:
        info = _bag_info(path)
    except (InputDataError, OSError, ValueError):
        return None
    if not info.start_time_ns:
        return None
    return datetime.datetime.fromtimestamp(info.start_time_ns / 1e9, datetime.timezone.utc)


def _one_line(error: BaseException) -> str:
    return ' '.join(str(error).split()) or type(error).__name__


# ---------------------------------------------------------------------------- tasks

@dataclasses.dataclass(frozen=True)
class FitTask:
    """What to do with one input (picklable; sent to the Dask workers).

    Attributes
    ----------
    path, input_format : str
        See :class:`FleetInput`.
    content_hash, config_hash : str
        See :func:`content_hash`, :func:`config_hash`.
    driver_id : str
    recorded_at : datetime or None
        Start of a bag's recording (UTC).
    settings : FitSettings
        Settings of every fit of this input (windows: ``initial_state``
        as chosen, ``'estimate'`` by default).
    repetitions : int
        Global fits per input or window (:func:`steer_estimator.estimate`).
    window_s, hop_s : float or None
        Window length and hop [s]; ``None``: the whole input is one fit.
    topics : dict or None
        ``--topic`` overrides for bags.
    speed : float or None
        Constant speed [m/s] of an input without a speed signal
        (``--speed``); ``None``: the vehicle's default.
    vehicle_given : bool
        ``settings.vehicle`` was asked for (``--vehicle``); otherwise a bag
        that records its vehicle is fitted with that one, as ``steer-fit`` does.
    """

    path: str
    input_format: str
    content_hash: str
    config_hash: str
    driver_id: str
    recorded_at: Optional[datetime.datetime]
    settings: FitSettings
    repetitions: int = 1
    window_s: Optional[float] = None
    hop_s: Optional[float] = None
    topics: Optional[Dict[str, str]] = None
    speed: Optional[float] = None
    vehicle_given: bool = False

    @property
    def key(self) -> str:
        """Stable key of the task (Dask task names derive from it)."""
        return hashlib.sha256(f'{self.path}\0{self.content_hash}\0{self.config_hash}'
                              .encode()).hexdigest()[:20]


def window_bounds(n_samples: int, dt: float, window_s: float, hop_s: Optional[float] = None
                  ) -> List[Tuple[int, int]]:
    """Sample ranges ``(start, stop)`` of the windows of an input.

    Windows of ``round(window_s / dt)`` samples start every ``round(hop_s /
    dt)`` samples (``hop_s`` defaults to ``window_s``: back to back); a tail
    shorter than a window is left out.

    Parameters
    ----------
    n_samples : int
    dt : float
        Sample time [s].
    window_s, hop_s : float
        Window length and hop [s], positive.

    Returns
    -------
    list of (int, int)
        Empty when the input is shorter than one window.
    """
    hop_s = window_s if hop_s is None else hop_s
    if not (window_s > 0 and hop_s > 0 and dt > 0):
        raise ValueError('window_s, hop_s and dt must be positive')
    length = max(1, int(round(window_s / dt)))
    hop = max(1, int(round(hop_s / dt)))
    return [(start, start + length) for start in range(0, n_samples - length + 1, hop)]


def _scalar(value):
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    return None


def _flatten_mapping(prefix: str, value, row: dict) -> None:
    """Scalar leaves of nested dicts as ``prefix_key_subkey`` columns."""
    if isinstance(value, Mapping):
        for key, item in value.items():
            _flatten_mapping(f'{prefix}_{key}', item, row)
    elif not isinstance(value, (list, tuple)):
        row[prefix] = _scalar(value)


def _summary_key(key: str) -> bool:
    return (key.startswith(('vaf', 'residual', 'noise')) or 'whiteness' in key)


def flatten_document(document: Mapping) -> dict:
    """One flat row from a ``steer-fit --json`` document.

    The rules are generic, so keys a newer engine adds become columns:

    * top-level scalars (``method``, ``model``, ``output``, ``fit_kind``,
      ``cost``, ``stable``, ``seed``, ``n_samples``, ``wall_time``, ...) keep
      their names;
    * ``parameters`` -> ``<name>``, ``std`` -> ``<name>_std``;
    * ``combinations`` -> ``<name>`` and ``<name>_std`` (``G*K_p``,
      ``G*K_c``; the combination ``K_t`` is the parameter ``K_t``, same value
      and standard error, one column);
    * dicts whose key starts with ``vaf``, ``residual`` or ``noise`` or
      contains ``whiteness`` -> their scalar leaves as
      ``<key>_<sub>[_<leaf>]`` (``vaf_torque``,
      ``vaf_closed_loop_lateral_error``, ``whiteness_p_value``,
      ``residual_whiteness_torque_std_inflation``, ``noise_model_order``,
      ...; lists such as the noise model's coefficients are left out);
    * ``unidentifiable``, ``weak``, ``sensors`` -> comma-separated names;
      ``determined`` -> the names determined, comma-separated;
      ``speed_range`` -> ``speed_min``, ``speed_max``; ``observer_growth`` ->
      its largest factor ``observer_growth_max``; ``input_noise`` ->
      ``input_noise_<signal>``;
      ``excitation.ok`` -> ``excitation_ok``; ``settings.initial_state`` ->
      ``initial_state_mode``; the number of ``repetitions``.

    Large or nested entries (covariance, identifiability, GA and LM
    histories, repetitions, settings) are not columns; the document itself
    stays the reference.
    """
    row: dict = {}
    for key, value in document.items():
        if key in _IGNORED_KEYS:
            continue
        if isinstance(value, Mapping):
            if _summary_key(key):
                _flatten_mapping(key, value, row)
            continue
        if isinstance(value, (list, tuple)):
            continue
        row[key] = _scalar(value)
    for name, value in (document.get('parameters') or {}).items():
        row[name] = _scalar(value)
    for name, value in (document.get('std') or {}).items():
        row[f'{name}_std'] = _scalar(value)
    for combination in document.get('combinations') or ():
        name = combination.get('name')
        if not name:
            continue
        if row.get(name) is None:
            row[name] = _scalar(combination.get('value'))
        if row.get(f'{name}_std') is None:
            row[f'{name}_std'] = _scalar(combination.get('std'))
    for key in ('unidentifiable', 'weak', 'sensors'):
        if key in document:
            row[key] = ','.join(document.get(key) or ())
    if 'determined' in document:
        row['determined'] = ','.join(n for n, ok in (document.get('determined') or {}).items()
                                     if ok)
    if document.get('speed_range'):
        row['speed_min'], row['speed_max'] = (_scalar(v) for v in document['speed_range'])
    growth = [v for v in (document.get('observer_growth') or {}).values() if v is not None]
    if growth:
        row['observer_growth_max'] = float(max(growth))
    for name, value in (document.get('input_noise') or {}).items():
        row[f'input_noise_{name}'] = _scalar(value)
    excitation = document.get('excitation')
    if isinstance(excitation, Mapping) and 'ok' in excitation:
        row['excitation_ok'] = bool(excitation['ok'])
    settings = document.get('settings')
    if isinstance(settings, Mapping) and 'initial_state' in settings:
        row['initial_state_mode'] = settings['initial_state']
    if isinstance(document.get('repetitions'), (list, tuple)):
        row['repetitions'] = len(document['repetitions'])
    return row


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.timezone.utc)


def _provenance(task: FitTask, index: int = 0, start: Optional[float] = None,
                end: Optional[float] = None) -> dict:
    return {'input': task.path, 'input_format': task.input_format,
            'content_hash': task.content_hash, 'config_hash': task.config_hash,
            'driver_id': task.driver_id, 'recorded_at': task.recorded_at,
            'window_index': index, 'window_start': start, 'window_end': end}


def error_row(task: FitTask, message: str, index: int = 0, start: Optional[float] = None,
              end: Optional[float] = None, input_note: Optional[str] = None) -> dict:
    """Make the row of an input (or window) that could not be fitted.

    Provenance, the requested model, output and method, ``fitted_at`` (when
    the row was made), ``error`` and ``input_note`` (a bag read from an
    unfinished recording); every fitted number is null.
    """
    row = _provenance(task, index, start, end)
    row.update({'model': task.settings.model, 'output': task.settings.output,
                'method': getattr(task.settings, 'method', None),
                'initial_state_mode': task.settings.initial_state,
                'fitted_at': _now(), 'error': message, 'input_note': input_note})
    return row


def _worker_address() -> Optional[str]:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return None


def _one_numba_thread() -> None:
    """One numba thread per task: a Dask worker runs one task per core."""
    import numba
    numba.set_num_threads(1)


def _fitted_row(task: FitTask, table, note, started: float, index: int = 0,
                input_note: Optional[str] = None, settings=None) -> dict:
    from steer_estimator.cli import _document
    from steer_estimator.estimation import estimate
    result = estimate(table, settings or task.settings, task.repetitions, progress=False)
    row = flatten_document(_document(task.path, result, note, input_note))
    row.update(_provenance(task, index, float(table.t[0]), float(table.t[-1])))
    row.update({'task_wall_time': time.perf_counter() - started,
                'worker': _worker_address(), 'fitted_at': _now(), 'error': None})
    return row


def _input_error(task: FitTask, error: BaseException) -> str:
    message = _one_line(error)
    return message if message.startswith(task.path) else f'{task.path}: {message}'


def load_prepared(task: FitTask):
    """Worker: read an input (:func:`steer_estimator.cli.load_input`) and resample it.

    Returns
    -------
    (SignalTable or None, str or None, str or None, str or None, FitSettings)
        The prepared table, the resampling note, the error message (table
        ``None``) of an input that cannot be read, the input note (a bag
        recovered from an unfinished recording; the ``input_note`` column;
        also with an error: a recovered bag that cannot be prepared),
        and the settings to fit it with (a bag's recorded vehicle unless
        ``task.vehicle_given``).
    """
    from steer_estimator.cli import prepare_input
    notes: List[str] = []
    settings = task.settings
    try:
        table, note, settings = prepare_input(task.path, settings, task.topics, task.speed,
                                              task.vehicle_given, notes)
        return table, note, None, '; '.join(notes) or None, settings
    except (InputDataError, ValueError, OSError) as error:
        return None, None, _input_error(task, error), '; '.join(notes) or None, settings


def fit_input(task: FitTask) -> List[dict]:
    """Worker: load and fit a whole input; one row (``error`` set if it failed).

    Only bad input is turned into an error row here; anything else raises,
    so that Dask retries the task (``retries``) before the client records it.
    """
    started = time.perf_counter()
    _one_numba_thread()
    table, note, error, input_note, settings = load_prepared(task)
    if error is not None:
        return [error_row(task, error, input_note=input_note)]
    try:
        return [_fitted_row(task, table, note, started, input_note=input_note,
                            settings=settings)]
    except (InputDataError, ValueError) as failure:
        return [error_row(task, _input_error(task, failure), 0, float(table.t[0]),
                          float(table.t[-1]), input_note)]


def plan_windows(loaded, task: FitTask):
    """Worker: the windows of a loaded input, or the error message.

    Returns
    -------
    list of (int, int, float, float) or str
        ``(start, stop, t_start, t_end)`` per window (samples; seconds of
        the first and last sample), or why there are none.
    """
    table, _, error, _, _ = loaded
    if error is not None:
        return error
    t = np.asarray(table.t, dtype=float)
    dt = task.settings.dt if task.settings.dt is not None else table.dt
    bounds = window_bounds(t.size, dt, task.window_s, task.hop_s)
    if not bounds:
        return (f'{task.path}: the input is {t.size * dt:.3g} s long, shorter than one '
                f'window (--window-s {task.window_s:g})')
    return [(a, b, float(t[a]), float(t[b - 1])) for a, b in bounds]


def fit_window(loaded, task: FitTask, index: int, start: int, stop: int) -> List[dict]:
    """Worker: fit window ``index`` (samples ``start:stop``) of a loaded input; one row."""
    started = time.perf_counter()
    _one_numba_thread()
    table, note, _, input_note, settings = loaded
    window = table.slice(start, stop)
    try:
        return [_fitted_row(task, window, note, started, index, input_note, settings)]
    except (InputDataError, ValueError) as failure:
        return [error_row(task, _input_error(task, failure), index, float(window.t[0]),
                          float(window.t[-1]), input_note)]


# ---------------------------------------------------------------------------- table

def _column(values: list, kind=None):
    if kind is not None:
        if pa.types.is_floating(kind):
            values = [None if v is None or (isinstance(v, float) and math.isnan(v))
                      else float(v) for v in values]
        return pa.array(values, type=kind)
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def rows_to_table(rows: Sequence[Mapping]):
    """Build a table of :data:`TABLE_SCHEMA` (plus columns of unknown keys) from rows.

    Columns of the schema come first, in its order, with its types (missing
    keys are null); keys not in the schema (e.g. from a newer engine) follow,
    sorted, with types inferred (strings when mixed).
    """
    schema = TABLE_SCHEMA
    arrays, fields = [], []
    for field in schema:
        arrays.append(_column([r.get(field.name) for r in rows], field.type))
        fields.append(field)
    extras = sorted({k for r in rows for k in r} - set(schema.names))
    for name in extras:
        column = _column([r.get(name) for r in rows])
        arrays.append(column)
        fields.append(pa.field(name, column.type, nullable=True))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def conform_table(table):
    """Cast a table to :data:`TABLE_SCHEMA`: add missing columns (null), order, cast.

    Columns outside the schema are kept after it (sorted); a fixed column
    that cannot be cast (a foreign file) raises ``ValueError``.
    """
    schema = TABLE_SCHEMA
    arrays, fields = [], []
    for field in schema:
        if field.name in table.column_names:
            column = table.column(field.name)
            if column.type != field.type:
                try:
                    column = column.cast(field.type)
                except pa.ArrowException as error:        # invalid, type, not implemented
                    raise ValueError(f'column {field.name}: {column.type} cannot be read as '
                                     f'{field.type} ({_one_line(error)})') from None
        else:
            column = pa.nulls(table.num_rows, type=field.type)
        arrays.append(column)
        fields.append(field)
    for name in sorted(set(table.column_names) - set(schema.names)):
        column = table.column(name)
        arrays.append(column)
        fields.append(pa.field(name, column.type, nullable=True))
    metadata = {_SCHEMA_KEY: SCHEMA_VERSION.encode()}
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=metadata))


def read_table(path):
    """Read a fleet table (Parquet), conformed to :data:`TABLE_SCHEMA`.

    Raises
    ------
    InputDataError
        The file is not a Parquet file, or not a fleet table (no ``input``
        column, a column of the wrong type).
    """
    import pyarrow.parquet as pq
    path = os.fspath(path)
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as error:
        raise InputDataError(f'{path}: not a readable Parquet file ({_one_line(error)})') \
            from None
    if 'input' not in table.column_names:
        raise InputDataError(f'{path}: not a steer-fleet table (no input column)')
    try:
        return conform_table(table)
    except ValueError as error:
        raise InputDataError(f'{path}: {error}') from None


def merge_tables(old, new, replaced_inputs: Iterable[str] = ()):
    """Rows of ``old`` whose input is not in ``replaced_inputs``, then ``new``.

    Tables of different versions concatenate (columns missing on one side
    are null; integer columns meeting floats become floats).  Rows are
    sorted by input and window.
    """
    import pyarrow.compute as pc
    parts = []
    replaced = sorted(set(replaced_inputs))
    if old is not None and old.num_rows:
        if replaced:
            keep = pc.invert(pc.is_in(old.column('input'), value_set=pa.array(replaced)))
            old = old.filter(keep)
        parts.append(conform_table(old))
    if new is not None and new.num_rows:
        parts.append(conform_table(new))
    if not parts:
        return conform_table(rows_to_table([]))
    table = pa.concat_tables(parts, promote_options='permissive') if len(parts) > 1 \
        else parts[0]
    table = conform_table(table)
    return table.sort_by([('input', 'ascending'), ('window_index', 'ascending')])


def _temporary_pattern(base: str):
    return re.compile(r'^\.' + re.escape(base) + r'\.tmp(\d+)(?:-\d+)?$')


def _remove_stale_temporaries(directory: str, base: str) -> List[str]:
    """Remove the temporary files of :func:`write_table` calls whose process is gone."""
    pattern = _temporary_pattern(base)
    removed = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for name in names:
        match = pattern.match(name)
        if not match:
            continue
        pid = int(match.group(1))
        if pid != os.getpid():
            try:
                os.kill(pid, 0)
                continue                    # that writer still runs
            except ProcessLookupError:
                pass
            except (PermissionError, OverflowError):
                continue
        try:
            os.remove(os.path.join(directory, name))
            removed.append(name)
        except OSError:
            pass
    return removed


_TEMPORARY_COUNTER = iter(range(1, 1 << 62))


def write_table(table, path, conform: bool = True) -> None:
    """Write a table as Parquet, atomically.

    A fleet table is cast to :data:`TABLE_SCHEMA` first
    (:func:`conform_table`); ``conform=False`` writes ``table`` as it is
    (e.g. :func:`drivers_table`).

    The table goes to a temporary file in the same directory
    (``.NAME.tmpPID-N``), which is flushed and fsynced and then renamed over
    ``path`` (:func:`os.replace`, atomic on POSIX), and the directory is
    fsynced.  An error or a kill at any moment leaves ``path`` as it was (the
    previous table, whole and readable) or the new table, never part of one.
    A killed writer leaves its temporary file; the next write removes the
    temporary files of processes that no longer run.
    """
    import pyarrow.parquet as pq
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    base = os.path.basename(path)
    _remove_stale_temporaries(directory, base)
    tmp = os.path.join(directory, f'.{base}.tmp{os.getpid()}-{next(_TEMPORARY_COUNTER)}')
    try:
        handle = os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), 'wb')
        with handle:
            pq.write_table(conform_table(table) if conform else table, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
        fsync_directory(directory)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def plan_tasks(tasks: Sequence[FitTask], existing=None, refit: str = 'none'
               ) -> Tuple[List[FitTask], List[FitTask]]:
    """Split tasks into those to fit and those whose rows are current.

    An input is current when ``existing`` has rows for its path and every
    one of them has its ``content_hash`` and ``config_hash`` (and, with
    ``refit='errors'``, no ``error``); ``refit='all'`` fits everything.

    Returns
    -------
    (list of FitTask, list of FitTask)
        To fit, and kept as they are.
    """
    if refit not in ('none', 'errors', 'all'):
        raise ValueError(f"refit must be 'none', 'errors' or 'all', got {refit!r}")
    state: Dict[str, List[tuple]] = {}
    if existing is not None and existing.num_rows and refit != 'all':
        columns = existing.select(['input', 'content_hash', 'config_hash', 'error'])
        for path, content, config, error in zip(*(c.to_pylist() for c in columns.columns)):
            state.setdefault(path, []).append((content, config, error))
    todo, kept = [], []
    for task in tasks:
        rows = state.get(task.path)
        current = bool(rows) and all(
            content == task.content_hash and config == task.config_hash
            and (refit != 'errors' or error is None) for content, config, error in rows)
        (kept if current else todo).append(task)
    return todo, kept


# ---------------------------------------------------------------------------- scheduling

def _failure_message(task: FitTask, error: BaseException) -> str:
    name = type(error).__name__
    if name == 'KilledWorker':
        return (f'{task.path}: workers died while running this fit, more often than the '
                f'scheduler allows (distributed.scheduler.allowed-failures; KilledWorker: '
                f'{_one_line(error)})')
    return f'{task.path}: the fit raised {name}: {_one_line(error)}'


def run_fleet(client, tasks: Sequence[FitTask], on_input: Callable[[FitTask, List[dict]], None],
              retries: int = 2, progress: bool = True, stream=None) -> int:
    """Fit tasks on a Dask cluster; call ``on_input(task, rows)`` once per input.

    Whole inputs are one task each (:func:`fit_input`).  Windowed inputs are
    a load task (:func:`load_prepared`, the table stays on the worker), a
    planning task (:func:`plan_windows`) and one task per window
    (:func:`fit_window`, scheduled next to the loaded table), submitted when
    the plan arrives.  ``retries`` is passed to ``client.submit``: a task
    that raises is run again up to that many times.  A task whose worker
    dies is rescheduled by the scheduler on another worker (up to
    ``distributed.scheduler.allowed-failures`` deaths, default 3, then
    ``KilledWorker``).  A task that still fails becomes an error row; it
    never stops the batch.

    Parameters
    ----------
    client : distributed.Client
    tasks : sequence of FitTask
    on_input : callable
        Called in the client with all rows of an input (in window order)
        when its last task has finished.
    retries : int
    progress : bool
        tqdm bar on ``stream`` (default stderr) over fits.
    stream : file, optional

    Returns
    -------
    int
        Number of rows produced.
    """
    from distributed import as_completed
    from tqdm import tqdm
    stream = sys.stderr if stream is None else stream
    bar = tqdm(total=sum(1 for t in tasks if t.window_s is None), unit='fit',
               desc='fits', file=stream, disable=not progress, dynamic_ncols=True)
    pending: Dict[str, dict] = {}   # per input: remaining tasks and rows by window index
    meta = {}
    produced = planned = 0
    windowed = [t for t in tasks if t.window_s is not None]
    if windowed:
        bar.set_postfix_str(f'planning windows of {len(windowed)} input(s)', refresh=False)
    futures = []
    for task in tasks:
        pending[task.key] = {'remaining': 1, 'rows': {}, 'load': None}
        if task.window_s is None:
            future = client.submit(fit_input, task, key=f'steer-fit-{task.key}',
                                   retries=retries, pure=False)
            meta[future.key] = ('fit', task, 0)
        else:
            load = client.submit(load_prepared, task, key=f'steer-load-{task.key}',
                                 retries=retries, pure=False)
            future = client.submit(plan_windows, load, task, key=f'steer-plan-{task.key}',
                                   retries=retries, pure=False)
            pending[task.key]['load'] = load
            meta[future.key] = ('plan', task, 0)
        futures.append(future)
    completed = as_completed(futures)

    def finish(task, index, rows):
        nonlocal produced
        entry = pending[task.key]
        entry['rows'][index] = rows
        entry['remaining'] -= 1
        if entry['remaining'] == 0:
            entry['load'] = None
            all_rows = [r for i in sorted(entry['rows']) for r in entry['rows'][i]]
            produced += len(all_rows)
            del pending[task.key]
            on_input(task, all_rows)

    try:
        for future in completed:
            kind, task, index = meta.pop(future.key)
            try:
                result = future.result()
            except Exception as error:   # the task raised after its retries, or KilledWorker
                result = _failure_message(task, error)
            future.release()
            if kind == 'plan':
                if isinstance(result, str):
                    planned += 1
                    bar.update(1)
                    bar.total += 1
                    finish(task, 0, [error_row(task, result)])
                    continue
                planned += 1
                if planned == len(windowed):
                    bar.set_postfix_str('', refresh=False)
                entry = pending[task.key]
                entry['remaining'] = len(result)
                bar.total += len(result)
                bar.refresh()
                for number, (start, stop, t0, t1) in enumerate(result):
                    window = client.submit(fit_window, entry['load'], task, number, start,
                                           stop, key=f'steer-window-{task.key}-{number}',
                                           retries=retries, pure=False)
                    meta[window.key] = ('window', task, (number, t0, t1))
                    completed.add(window)
                continue
            bar.update(1)
            if kind == 'window':
                number, t0, t1 = index
                rows = result if not isinstance(result, str) else [
                    error_row(task, result, number, t0, t1)]
                finish(task, number, rows)
            else:
                rows = result if not isinstance(result, str) else [error_row(task, result)]
                finish(task, 0, rows)
            errors = sum(1 for r in rows if r.get('error'))
            if errors:
                bar.set_postfix_str(f'{errors} error(s) in {os.path.basename(task.path)}',
                                    refresh=False)
    finally:
        bar.close()
    return produced


# ---------------------------------------------------------------------------- population view

@dataclasses.dataclass
class DriverSummary:
    """Summary of one driver's fitted rows.

    Attributes
    ----------
    driver_id : str
    fits : int
        Rows without an error and without a ``refusal`` (the profiles).
    errors : int
        Rows with an error.
    refused : int
        Fitted rows the engine refused as a profile (``refusal`` set, e.g.
        innovations far from white); left out of the statistics.
    median : dict
        Median of each quantity over the driver's fits (model units).
    spread : dict
        Robust relative spread [%]: ``100 * 1.4826 * MAD / |median|``
        (the standard deviation over the median for normally scattered
        values); ``nan`` with fewer than 2 fits.
    drift : dict
        Slope of a straight line through the values in drive order, in
        percent of the median per drive [%/drive]; ``nan`` with fewer than 3
        fits.  Drive order: ``recorded_at``, then input path, then window.
    values : dict
        Each quantity's values in drive order (``nan`` where missing).
    pooled, pooled_std : dict
        The driver's profile over all its fits, with its standard error
        (model units; :func:`pooled_estimate`: the drives weighted by their
        own standard errors, the error scaled up by ``consistency`` where
        the drives disagree more than their errors say); ``nan`` where no
        fit has a standard error.
    consistency : dict
        Birge ratio of the drives about the pooled value,
        ``sqrt(chi2 / (n - 1))``: about 1 when the drives agree within
        their standard errors, well above 1 when the driver varied between
        drives (or the errors are too small); ``nan`` with fewer than 2.
    """

    driver_id: str
    fits: int
    errors: int
    refused: int
    median: Dict[str, float]
    spread: Dict[str, float]
    drift: Dict[str, float]
    values: Dict[str, np.ndarray]
    pooled: Dict[str, float] = dataclasses.field(default_factory=dict)
    pooled_std: Dict[str, float] = dataclasses.field(default_factory=dict)
    consistency: Dict[str, float] = dataclasses.field(default_factory=dict)


def pooled_estimate(values, stds) -> Tuple[float, float, float, int]:
    """One quantity of one driver, pooled over drives by inverse variance.

    Each fit's value comes with its standard error (the engine's, already
    inflated where its residuals stay coloured).  The fits are combined by
    their inverse variances -- the maximum-likelihood combination of
    independent drives of one unchanged driver -- so ``n`` drives of equal
    quality give about ``1/sqrt(n)`` of one drive's error.  Positive
    quantities (gains, time constants) are pooled in log space: their
    errors scale with the value, so pooling the values themselves would
    favour low estimates (when every value of the quantity is positive;
    otherwise, e.g. a delay ``tau_p`` estimated at 0, the values are
    pooled as they are).  Where the drives scatter more than their errors
    say (Birge ratio ``R = sqrt(chi2 / (n - 1)) > 1``: the driver changed
    between drives, or the errors are too small), the pooled error is
    scaled by ``R`` -- the usual treatment of inconsistent measurements
    (Birge 1932; the Particle Data Group's scale factor).

    Parameters
    ----------
    values, stds : array_like
        Estimates and their standard errors, one per fit (model units).
        Fits whose value or error is missing, not finite, or whose error
        is not positive are left out.

    Returns
    -------
    (float, float, float, int)
        Pooled value, its standard error (scaled by ``max(1, R)``), the
        Birge ratio ``R`` (``nan`` for one fit) and the number of fits
        used; ``(nan, nan, nan, 0)`` when none can be used.
    """
    values = np.asarray(values, dtype=float)
    stds = np.asarray(stds, dtype=float)
    if values.shape != stds.shape:
        raise ValueError(f'values {values.shape} and stds {stds.shape} differ in shape')
    use = np.isfinite(values) & np.isfinite(stds) & (stds > 0)
    values, stds = values[use], stds[use]
    n = int(values.size)
    if not n:
        return math.nan, math.nan, math.nan, 0
    logarithmic = bool(np.all(values > 0))
    # delta method: the log's standard error is the relative standard error
    y, s = (np.log(values), stds / values) if logarithmic else (values, stds)
    weights = 1.0 / s ** 2
    centre = float(np.sum(weights * y) / np.sum(weights))
    error = float(1.0 / math.sqrt(np.sum(weights)))
    birge = (math.sqrt(float(np.sum(weights * (y - centre) ** 2)) / (n - 1))
             if n >= 2 else math.nan)
    if n >= 2:
        error *= max(1.0, birge)
    if logarithmic:
        centre = math.exp(centre)
        error *= centre
    return centre, error, birge, n


def _natural_key(text: str):
    return [int(p) if p.isdigit() else p for p in re.split(r'(\d+)', text or '')]


def _quantities(columns: Mapping[str, list]) -> Tuple[str, ...]:
    """Pick the quantities to summarize (simplified model: K_p, K_c for the combinations)."""
    def has(name):
        return name in columns and any(v is not None for v in columns[name])
    if any(has(n) for n in ('G*K_p', 'G*K_c')):
        return IDENTIFIABLE_QUANTITIES
    return tuple(n for n in ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p') if has(n))


def summarize(table, quantities: Optional[Sequence[str]] = None
              ) -> Tuple[Tuple[str, ...], List[DriverSummary]]:
    """Per-driver medians, spread and drift of the identifiable quantities.

    Rows with an ``error`` and fitted rows with a ``refusal`` (the engine
    says the fit is not a profile) are counted but left out of the
    statistics.

    Parameters
    ----------
    table : pyarrow.Table
        A fleet table (:func:`read_table`).
    quantities : sequence of str, optional
        Columns to summarize; default :data:`IDENTIFIABLE_QUANTITIES` (for a
        simplified-model table K_p, K_c, T_I, T_L, tau_p).

    Returns
    -------
    (tuple of str, list of DriverSummary)
        The quantities and one summary per driver, sorted by driver id
        (natural order: ``driver_2`` before ``driver_10``).
    """
    columns = table.to_pydict()
    quantities = tuple(quantities or _quantities(columns))
    n = table.num_rows
    stamps = columns.get('recorded_at') or [None] * n
    order = sorted(range(n), key=lambda i: (
        stamps[i] is None, stamps[i].timestamp() if stamps[i] is not None else 0.0,
        _natural_key(columns['input'][i]), columns['window_index'][i] or 0))
    by_driver: Dict[str, List[int]] = {}
    for i in order:
        by_driver.setdefault(columns['driver_id'][i] or '', []).append(i)
    refusals = columns.get('refusal') or [None] * n
    summaries = []
    for driver in sorted(by_driver, key=_natural_key):
        rows = by_driver[driver]
        refused = [i for i in rows if not columns['error'][i] and refusals[i]]
        good = [i for i in rows if not columns['error'][i] and not refusals[i]]
        values, median, spread, drift = {}, {}, {}, {}
        pooled, pooled_std, consistency = {}, {}, {}
        for q in quantities:
            v = _floats(columns, q, good)
            values[q] = v
            pooled[q], pooled_std[q], consistency[q], _ = pooled_estimate(
                v, _floats(columns, f'{q}_std', good))
            finite = v[np.isfinite(v)]
            m = float(np.median(finite)) if finite.size else math.nan
            median[q] = m
            spread[q] = (100.0 * 1.4826 * float(np.median(np.abs(finite - m))) / abs(m)
                         if finite.size >= 2 and m != 0 else math.nan)
            index = np.flatnonzero(np.isfinite(v))
            drift[q] = (100.0 * float(np.polyfit(index, v[index], 1)[0]) / abs(m)
                        if index.size >= 3 and m != 0 else math.nan)
        summaries.append(DriverSummary(driver, len(good), len(rows) - len(good) - len(refused),
                                       len(refused), median, spread, drift, values,
                                       pooled, pooled_std, consistency))
    return quantities, summaries


def _floats(columns: Mapping[str, list], name: str, rows: Sequence[int]) -> np.ndarray:
    """Column ``name`` at ``rows`` as floats (``nan`` for nulls and for a missing column)."""
    if name not in columns:
        return np.full(len(rows), np.nan)
    column = columns[name]
    return np.array([np.nan if column[i] is None else column[i] for i in rows], dtype=float)


def drivers_table(quantities: Sequence[str], summaries: Sequence[DriverSummary]):
    """One row per driver: the pooled profile, its errors and the summary statistics.

    Columns: ``driver_id``, ``fits``, ``errors``, ``refused``, and per
    quantity ``q`` the pooled value ``q`` and its standard error ``q_std``
    (:func:`pooled_estimate`), ``q_consistency`` (Birge ratio),
    ``q_median``, ``q_spread`` [%] and ``q_drift`` [%/drive] (see
    :class:`DriverSummary`); floats are null where not defined.

    Returns
    -------
    pyarrow.Table
    """
    def column(values):
        return pa.array([v if v is not None and math.isfinite(v) else None for v in values],
                        type=pa.float64())
    data = {'driver_id': pa.array([s.driver_id for s in summaries], type=pa.string())}
    for name in ('fits', 'errors', 'refused'):
        data[name] = pa.array([getattr(s, name) for s in summaries], type=pa.int64())
    for q in quantities:
        data[q] = column([s.pooled.get(q, math.nan) for s in summaries])
        data[f'{q}_std'] = column([s.pooled_std.get(q, math.nan) for s in summaries])
        data[f'{q}_consistency'] = column([s.consistency.get(q, math.nan) for s in summaries])
        for statistic in ('median', 'spread', 'drift'):
            data[f'{q}_{statistic}'] = column([getattr(s, statistic)[q] for s in summaries])
    return pa.table(data)


def _fmt(value: float, digits: int = 4) -> str:
    return '-' if value is None or not math.isfinite(value) else f'{value:.{digits}g}'


def format_summary(quantities: Sequence[str], summaries: Sequence[DriverSummary]) -> str:
    """Text tables: per driver median, spread, drift; the pooled profiles; the population.

    Per driver: fits used, error rows (``err``) and refused fits (``ref``);
    then each driver's pooled value ± standard error and Birge ratio ``R``
    (:func:`pooled_estimate`).

    The population lines give, per quantity, the median of the drivers'
    medians, the spread between drivers (robust, of the medians) and the
    median spread within a driver: drivers are told apart where the first
    is well above the second.
    """
    head = f'{"driver":<16} {"fits":>5} {"err":>4} {"ref":>4}'
    for q in quantities:
        head += f'  {q + " med":>11} {"sprd%":>6} {"drift%":>6}'
    lines = [head]
    for s in summaries:
        line = f'{s.driver_id[:16]:<16} {s.fits:>5} {s.errors:>4} {s.refused:>4}'
        for q in quantities:
            line += f'  {_fmt(s.median[q]):>11} {_fmt(s.spread[q], 3):>6} {_fmt(s.drift[q], 2):>6}'
        lines.append(line)
    lines += ['', 'pooled profile per driver (the fits weighted by their standard errors; '
              '± one standard error, scaled by R where R > 1; R: Birge ratio, about 1 when '
              'the drives agree within their errors)']
    head = f'{"driver":<16} {"fits":>5}'
    for q in quantities:
        head += f'  {q:>20} {"R":>5}'
    lines.append(head)
    for s in summaries:
        line = f'{s.driver_id[:16]:<16} {s.fits:>5}'
        for q in quantities:
            value, error = s.pooled.get(q, math.nan), s.pooled_std.get(q, math.nan)
            text = f'{_fmt(value)}±{_fmt(error, 2)}' if math.isfinite(value) else '-'
            line += f'  {text:>20} {_fmt(s.consistency.get(q, math.nan), 2):>5}'
        lines.append(line)
    fits = sum(s.fits for s in summaries)
    errors = sum(s.errors for s in summaries)
    refused = sum(s.refused for s in summaries)
    lines += ['', f'population: {len(summaries)} driver(s), {fits} fit(s), {errors} error row(s), '
              f'{refused} refused fit(s)']
    for q in quantities:
        medians = np.array([s.median[q] for s in summaries], dtype=float)
        medians = medians[np.isfinite(medians)]
        within = np.array([s.spread[q] for s in summaries], dtype=float)
        within = within[np.isfinite(within)]
        if not medians.size:
            continue
        centre = float(np.median(medians))
        inside = float(np.median(within)) if within.size else math.nan
        between = (100.0 * 1.4826 * float(np.median(np.abs(medians - centre))) / abs(centre)
                   if medians.size >= 2 and centre != 0 else math.nan)
        lines.append(f'  {q:<6} median {_fmt(centre)}, between drivers {_fmt(between, 3)} %, '
                     f'within a driver {_fmt(inside, 3)} %')
    return '\n'.join(lines)


def _robust_limits(values, fraction: float = 0.05) -> Optional[Tuple[float, float]]:
    """Log-axis limits holding the central ``1 - 2 fraction`` of the positive values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:
        return None
    low, high = np.quantile(v, [fraction, 1.0 - fraction])
    if high <= low:
        low, high = low / 1.5, high * 1.5
    margin = (high / low) ** 0.08
    return float(low / margin), float(high * margin)


def _log_axis(axis, limits: Tuple[float, float]) -> None:
    """Log scale within ``limits``, with readable ticks however narrow the range."""
    from matplotlib.ticker import FormatStrFormatter, LogLocator, MaxNLocator, NullFormatter
    if axis.axis_name == 'x':
        axis.axes.set_xscale('log')
        axis.axes.set_xlim(*limits)
    else:
        axis.axes.set_yscale('log')
        axis.axes.set_ylim(*limits)
    span = limits[1] / limits[0]
    if span < 10:
        axis.set_major_locator(MaxNLocator(5))
        axis.set_major_formatter(FormatStrFormatter('%g'))
    elif span < 1e3:
        axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FormatStrFormatter('%g'))
    axis.set_minor_formatter(NullFormatter())


def plot_summary(path, quantities: Sequence[str], summaries: Sequence[DriverSummary],
                 title: str = '', dpi: int = 90) -> None:
    """PNG of the population: per-driver medians and spread, drift, scatter.

    Row 1: each driver's median (dot) and interquartile range (bar) per
    quantity, drivers sorted by that median, and beside them (black) the
    95 % interval of the driver's pooled value (:func:`pooled_estimate`).
    Row 2: drift -- every fit over its driver's median, over the drive
    number, one line per driver.
    Row 3: the population scatter of pairs of quantities, every fit a small
    dot and every driver's median a large one, drivers as colours.  Axes are
    logarithmic (the quantities are positive and scatter over decades when
    fits fail) and clipped to the central 90 % of the values, so a few
    run-away fits do not flatten the rest.  ``dpi``: resolution of the PNG
    (the figure is 16 x 8.4 inches for five quantities).  Written to a
    temporary name and renamed.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator
    quantities = list(quantities)
    columns = max(len(quantities), 1)
    figure, axes = plt.subplots(3, columns, figsize=(3.2 * columns, 8.4), squeeze=False)
    colours = plt.get_cmap('tab20')
    colour = {s.driver_id: colours(i % 20) for i, s in enumerate(summaries)}
    everything = {q: np.concatenate([s.values[q] for s in summaries] or [np.empty(0)])
                  for q in quantities}
    limits = {q: _robust_limits(everything[q]) for q in quantities}
    ratios = np.concatenate([s.values[q] / s.median[q] for q in quantities for s in summaries
                             if math.isfinite(s.median[q]) and s.median[q] > 0]
                            or [np.empty(0)])
    ratio_limits = _robust_limits(ratios)
    if ratio_limits is not None:
        widest = max(ratio_limits[1], 1.0 / ratio_limits[0], 1.1)
        ratio_limits = (1.0 / widest, widest)
    for k, q in enumerate(quantities):
        ax = axes[0][k]
        ranked = sorted((s for s in summaries if math.isfinite(s.median[q])),
                        key=lambda s: s.median[q])
        for rank, s in enumerate(ranked):
            v = s.values[q][np.isfinite(s.values[q])]
            low, high = np.percentile(v, [25, 75]) if v.size else (np.nan, np.nan)
            ax.plot([rank, rank], [low, high], color=colour[s.driver_id], lw=1.5, alpha=0.7)
            ax.plot(rank, s.median[q], 'o', color=colour[s.driver_id], ms=3)
            pooled, error = s.pooled.get(q, math.nan), s.pooled_std.get(q, math.nan)
            if math.isfinite(pooled) and math.isfinite(error):
                low, high = max(pooled - 1.96 * error, pooled / 100.0), pooled + 1.96 * error
                ax.plot([rank + 0.3] * 2, [low, high], color='k', lw=0.7, alpha=0.8)
        ax.set_title(f'{q}: median, IQR; pooled 95 % (black)', fontsize=9)
        ax.set_xlabel('driver (sorted)', fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax = axes[1][k]
        for s in summaries:
            v = s.values[q]
            if math.isfinite(s.median[q]) and s.median[q] > 0 and v.size:
                ax.plot(np.arange(1, v.size + 1), v / s.median[q], '-',
                        color=colour[s.driver_id], lw=0.8, alpha=0.6, marker='.', ms=3)
        ax.axhline(1.0, color='k', lw=0.6)
        ax.set_title(f'{q}: drift over drives', fontsize=9)
        ax.set_xlabel('drive', fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if k == 0:
            ax.set_ylabel('fit / driver median', fontsize=8)
        ax = axes[2][k]
        other = quantities[(k + 1) % len(quantities)]
        for s in summaries:
            ax.plot(s.values[q], s.values[other], '.', color=colour[s.driver_id], ms=3,
                    alpha=0.5)
            ax.plot(s.median[q], s.median[other], 'o', color=colour[s.driver_id], ms=6,
                    mec='k', mew=0.4, label=s.driver_id)
        ax.set_xlabel(q, fontsize=8)
        ax.set_ylabel(other, fontsize=8)
        ax.set_title('population (drivers as colours)', fontsize=9)
        for ax, limit, axis in ((axes[0][k], limits[q], 'y'), (axes[1][k], ratio_limits, 'y'),
                                (axes[2][k], limits[q], 'x'), (axes[2][k], limits[other], 'y')):
            if limit is None:
                continue
            _log_axis(ax.xaxis if axis == 'x' else ax.yaxis, limit)
    for row in axes:
        for ax in row:
            ax.tick_params(labelsize=7)
    if 0 < len(summaries) <= 12 and quantities:
        axes[2][-1].legend(fontsize=6, loc='best')
    fits = sum(s.fits for s in summaries)
    figure.suptitle(title or f'fleet: {len(summaries)} drivers, {fits} fits', fontsize=11)
    figure.tight_layout()
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    root, ext = os.path.splitext(path)
    tmp = f'{root}.tmp{os.getpid()}{ext or ".png"}'
    try:
        figure.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        plt.close(figure)
        if os.path.exists(tmp):
            os.remove(tmp)
