"""Travel-time oracle over the road network."""

from ridepool_sumo.network.travel_times import TravelTimes

__all__ = ["TravelTimes"]
