"""``python -m ridepool_sumo.plot``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("plot", __name__)
