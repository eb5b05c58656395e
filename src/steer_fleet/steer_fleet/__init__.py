"""``steer-fleet``: every drive of a fleet fitted on a Dask cluster into one Parquet table.

``steer_fleet.fleet`` -- discovery, content hashes, the fit tasks, the table
and its schema, the population summary and the pooled profiles (no Dask client
is needed to use it); ``steer_fleet.fleet_cli`` -- the command.  The fits are
``steer_estimator``'s; this package adds Dask, distributed and pyarrow, which
the onboard estimator does not need.
"""

__all__ = []
