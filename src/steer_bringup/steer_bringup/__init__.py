"""The steer nodes put together: launch files, parameter files, ``steer-demo``, fault injection.

``steer_bringup.demo`` -- ``steer-demo``, the simulator and the estimator (and
with ``--control`` the controller) in one process; ``steer_bringup.faults`` --
fault injection into the ROS-free cores of the online loop (the estimator's
``OnlineEstimator`` and the controller's ``HumanLikeController``).  The launch
files (``launch/``) and the parameter files (``config/``) are installed to the
package's share directory.  Nothing is imported here, so ``import
steer_bringup`` loads neither the simulator nor the estimator.
"""

__all__ = []
