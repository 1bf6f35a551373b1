"""``python -m ridepool_sumo.scenario``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("scenario", __name__)
