"""``python -m ridepool_sumo.replay``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("replay", __name__)
