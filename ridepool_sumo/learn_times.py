"""``python -m ridepool_sumo.learn_times``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("learn-times", __name__)
