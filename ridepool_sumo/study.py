"""``python -m ridepool_sumo.study``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("study", __name__)
