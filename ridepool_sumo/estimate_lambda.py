"""``python -m ridepool_sumo.estimate_lambda``: :mod:`ridepool_sumo.apps.main`."""

from ridepool_sumo.apps.main import launch

launch("estimate-lambda", __name__)
