"""``python -m ridepool_sumo.compare``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("compare", __name__)
