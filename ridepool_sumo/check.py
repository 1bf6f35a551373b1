"""``python -m ridepool_sumo.check``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("check", __name__)
