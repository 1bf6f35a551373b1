"""``python -m ridepool_sumo.learn``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("learn", __name__)
