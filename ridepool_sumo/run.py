"""``python -m ridepool_sumo.run``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("run", __name__)
