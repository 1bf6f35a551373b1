"""The book check reading SUMO's stop and person outputs: which SUMO stop performed an act, where
SUMO's outputs do not say (early boarders, stops restarted in place, rides that never moved)."""

from __future__ import annotations

import pandas as pd

from ridepool_sumo.audit import SumoStop, _performing_stops, sumo_stop_times
from ridepool_sumo.sumo_io.outputs import STOPINFO_FILE, TRIPINFO_FILE


def test_a_passenger_who_boarded_early_is_found_at_the_stop_that_loaded_more_than_it_listed():
    """Seen on a city's SUMO run: a taxi's stop for a drop-off let a waiting passenger board early
    (loaded 1, listing no pickup). A stop that did only its own listed acts is not the early
    boarder's; a stop that loaded more than it lists is."""
    stops = [
        SumoStop(47000.0, 47060.0, {"pickup p2"}, 1, 0, ("10_0", 25.0)),
        SumoStop(48022.0, 48081.0, {"dropOff p1"}, 1, 1, ("11_0", 25.0)),
    ]
    assert _performing_stops(stops, "pickup", "p3", 48081.0) == [48022.0]
    assert _performing_stops(stops, "pickup", "p2", 48081.0) == [47000.0]
    assert _performing_stops(stops, "dropOff", "p1", 48081.0) == [48022.0]
    assert _performing_stops(stops[:1], "pickup", "p3", 48081.0) == [], "a stop that did only its own act"


def test_a_stop_restarted_in_place_is_one_stop_in_parts():
    """Seen on Manhattan's runs. A re-dispatch while a taxi stood restarts its stop a second later,
    and SUMO's outputs do not say who boarded or alighted in which part, so any part up to the
    person's ride that (un)loaded someone is the booking. Taxi 469 (imposed day): the first part
    let one early boarder on, the restart a second one and did the drop-off. Taxi 6 (+20 %): an
    early drop-off in the first part, the listed one in the restart, each part listing only the
    listed one."""
    here, there = ("4404_0", 25.0), ("4133_0", 25.0)
    stops = [
        SumoStop(69416.0, 69476.0, {"pickup p9"}, 1, 0, there),
        SumoStop(69777.0, 69780.0, {"dropOff p9"}, 1, 0, here),
        SumoStop(69781.0, 69810.0, {"dropOff p9"}, 1, 1, here),
    ]
    assert _performing_stops(stops, "pickup", "p5", 69810.0) == [69777.0, 69781.0]
    assert _performing_stops(stops, "dropOff", "p9", 69810.0) == [69781.0]
    elsewhere = stops[:2] + [SumoStop(69790.0, 69810.0, {"dropOff p9"}, 1, 1, there)]
    assert _performing_stops(elsewhere, "pickup", "p5", 69810.0) == [69790.0], "ten seconds apart, elsewhere"
    alighting = [
        SumoStop(63372.0, 63434.0, {"pickup p4", "pickup p8"}, 2, 0, there),
        SumoStop(63545.0, 63600.0, {"dropOff p8"}, 0, 1, here),
        SumoStop(63601.0, 63617.0, {"dropOff p8"}, 0, 1, here),
    ]
    assert _performing_stops(alighting, "dropOff", "p7", 63594.0) == [63545.0]
    assert _performing_stops(alighting, "dropOff", "p8", 63617.0) == [63545.0, 63601.0]
    assert _performing_stops(alighting[:2], "dropOff", "p7", 63594.0) == [], "the stop did only its own act"


def test_early_boarders_at_a_stop_begun_again_where_the_taxi_stood_may_be_at_either():
    """Seen at +20 % traffic (taxi 1078, 18:09): a drop-off stop let one waiting passenger on and
    ended at a re-dispatch; the taxi stood 41 s and the stop began again at the same place, let a
    second one on and did the drop-off. Both stops loaded one person they do not list, and SUMO's
    outputs do not say who boarded at which, so either is the booking; a stop at that place after
    the taxi was elsewhere is another stop."""
    here, there = ("4404_0", 25.0), ("4133_0", 25.0)
    stops = [
        SumoStop(68400.0, 68460.0, {"pickup p64409"}, 1, 0, there),
        SumoStop(68997.0, 69000.0, {"dropOff p64409"}, 1, 0, here),
        SumoStop(69041.0, 69060.0, {"dropOff p64409"}, 1, 1, here),
    ]
    assert _performing_stops(stops, "pickup", "p69300", 69060.0) == [68997.0, 69041.0]
    assert _performing_stops(stops, "dropOff", "p64409", 69060.0) == [69041.0]
    away = [stops[1], SumoStop(69020.0, 69030.0, {"pickup p7"}, 1, 0, there), stops[2]]
    assert _performing_stops(away, "pickup", "p69300", 69060.0) == [69041.0], "the taxi was elsewhere between"
    assert _performing_stops(stops, "pickup", "p69300", 69010.0) == [68997.0], "only stops up to the ride"


def test_a_ride_that_never_moved_is_found_at_its_one_stop(tmp_path):
    """Seen on a Manhattan run: a request whose origin and destination share a stop was picked up
    and dropped off at one SUMO stop, and SUMO's person output gave its ride no departure
    (``depart="-1"``). Its pickup is that stop's, as its drop-off is."""
    (tmp_path / STOPINFO_FILE).write_text(
        '<stops>\n  <stopinfo id="v1" started="70812.00" ended="74760.00" initialPersons="0" loadedPersons="1"'
        ' unloadedPersons="1" actType="pickup p7 (3),dropOff p7 (3)"/>\n</stops>\n'
    )
    (tmp_path / TRIPINFO_FILE).write_text(
        '<tripinfos>\n  <personinfo id="p7" depart="70409.00">\n'
        '    <ride vehicle="v1" depart="-1" arrival="70821.00" routeLength="0.00"/>\n  </personinfo>\n</tripinfos>\n'
    )
    served = pd.DataFrame(
        {"request_id": [7], "vehicle": [1], "status": ["served"], "t_pickup_s": [70812.0], "t_dropoff_s": [70812.0]}
    )
    assert sumo_stop_times(served, tmp_path)["violations"] == 0
    assert sumo_stop_times(served.assign(t_pickup_s=70900.0), tmp_path)["violations"] == 1
