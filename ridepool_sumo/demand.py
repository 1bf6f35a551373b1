"""``python -m ridepool_sumo.demand``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("demand", __name__)
