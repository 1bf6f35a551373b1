"""Background traffic and what-if scenarios: the scenario file, closures, the volume calibration and
a run with background traffic, with the real libsumo on the generated 6x6 grid."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import BACKGROUND_VTYPES, assert_drawn_png, background_grid, calibrated, dense_demand

from ridepool_sumo.apps.calibrate.report import write_report
from ridepool_sumo.apps.calibrate.rounds import _rounds, calibrate_volumes, calibrate_with_fleet
from ridepool_sumo.apps.calibrate.search import (
    WINDOW_MAX_STEP,
    StartingPoints,
    elasticity_of,
    in_context,
    next_volume,
    starting_points,
    step_window,
    unsettled,
)
from ridepool_sumo.apps.calibrate.store import HourResult, adopt, volumes_from
from ridepool_sumo.apps.study.collect import realised_vs_data
from ridepool_sumo.audit import audit_books, failed_checks
from ridepool_sumo.calibration.routes import random_od_routes
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.errors import UsageError
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.paths import is_staging
from ridepool_sumo.policies import make_policy
from ridepool_sumo.results import code_digest
from ridepool_sumo.scenario import PROJECT_ROOT, SCENARIOS_DIR, build_scenario
from ridepool_sumo.scenario.closures import CLOSED_TIME_S, closed_edges
from ridepool_sumo.scenario.spec import CalibrationFleet, ClosureSpec, read_spec, scenario_files
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.sumo.backend import SumoBackend
from ridepool_sumo.sim.sumo.statistics import traffic_statistics
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.match import weighted_quantiles
from ridepool_sumo.traffic.od import ODModel, even_weights
from ridepool_sumo.traffic.trips import BACKGROUND_PREFIX, Trips, sample_trips
from ridepool_sumo.traffic.volumes import (
    VolumeSettings,
    background_dir,
    background_key,
    calibrated_volumes,
    stored_hours,
)
from ridepool_sumo.traffic.world import free_flow_times


# -- the scenario files -------------------------------------------------------------------------------
def write_scenario(root, name: str, text: str) -> None:
    (root / name).mkdir()
    (root / name / "scenario.toml").write_text(text)


BASE = '[network]\nsource = "data:manhattan"\n[sumo]\nvtypes = "%s"\n' % (
    SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"
)


def test_a_derived_scenario_inherits_field_by_field_and_shares_the_build(tmp_path):
    write_scenario(
        tmp_path,
        "base",
        BASE + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ntau_s = 600.0\n' % BACKGROUND_VTYPES,
    )
    write_scenario(
        tmp_path,
        "more",
        '[scenario]\nextends = "base"\n[background]\nfactor = 1.2\nfactor_by_hour = {"17" = 1.5}\n[closures]\nedges = [1]\n',
    )
    write_scenario(
        tmp_path, "meso", '[scenario]\nextends = "more"\n[sumo]\nmesosim = true\nvtypes = "%s"\n' % BACKGROUND_VTYPES
    )
    spec = read_spec("more", tmp_path)
    assert (spec.background.tau_s, spec.background.factor, spec.build_owner) == (600.0, 1.2, "base")
    assert spec.background.hour_factors()[17] == pytest.approx(1.8) and spec.background.hour_factors()[16] == 1.2
    assert spec.closures.edge_ids == (1,)
    meso = read_spec("meso", tmp_path)
    assert meso.mesosim and meso.build_owner == "meso"  # another vType file: its own build
    assert not meso.closures and meso.background.factor == 1.2  # closures are not inherited, the rest is


def test_a_run_depends_on_its_own_scenario_files_only(tmp_path):
    """What a run's code digest hashes of the scenarios: its chain's folders (builds aside) and the
    files they name elsewhere, so that adding or editing another scenario keeps a study's runs."""
    write_scenario(
        tmp_path, "base", BASE + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\n' % BACKGROUND_VTYPES
    )
    (tmp_path / "base" / "build").mkdir()
    (tmp_path / "base" / "build" / "net.xml").write_text("generated")
    (tmp_path / "base" / "notes.txt").write_text("rationale")
    write_scenario(tmp_path, "more", '[scenario]\nextends = "base"\n[background]\nfactor = 1.2\n')
    write_scenario(tmp_path, "other", '[scenario]\nextends = "base"\n[background]\nfactor = 0.8\n')
    vtypes = SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"
    expected = sorted(
        [
            tmp_path / "base" / "scenario.toml",
            tmp_path / "base" / "notes.txt",
            tmp_path / "more" / "scenario.toml",
            vtypes,
            BACKGROUND_VTYPES,
        ]
    )
    assert scenario_files("more", tmp_path) == expected
    assert tmp_path / "more" / "scenario.toml" not in scenario_files("other", tmp_path)
    whatif, base = "manhattan-fifth-avenue-holiday", "manhattan-background"
    assert SCENARIOS_DIR / whatif / "scenario.toml" not in scenario_files(base, SCENARIOS_DIR)
    assert set(scenario_files(base, SCENARIOS_DIR)) < set(scenario_files(whatif, SCENARIOS_DIR))
    assert code_digest(base, "sumo") != code_digest(whatif, "sumo")


@pytest.mark.parametrize(
    "text, message",
    [
        ('[scenario]\nextends = "loop"\n', "cycle"),
        ('[scenario]\nextends = "nowhere"\n', "no scenario 'nowhere'"),
        (BASE + "[background]\nfactr = 2\n", "unknown field 'factr'"),
        (BASE + '[traffic]\nmode = "heavy"\n', "[traffic] mode"),
        (
            BASE + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\nfactor = -1\n' % BACKGROUND_VTYPES,
            "[background] factor",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\nfactor_by_hour = {"25" = 1.1}\n'
            % BACKGROUND_VTYPES,
            "factor_by_hour.25: Input should be less than or equal to 23",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\njam_relief = "stall"\n' % BACKGROUND_VTYPES,
            "[background] unknown field 'jam_relief'",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\n'
            % (SCENARIOS_DIR / "manhattan" / "vtypes.add.xml"),
            'no vType id="background"',
        ),
        (BASE + "[closures]\npolygon = [[1.0, 2.0]]\n", "polygon"),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ncalibration_fleet = { size = 2000, policy = "myopic" }\n'
            % BACKGROUND_VTYPES,
            "calibration_fleet.date: Field required",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ncalibration_fleet = { size = 0, policy = "myopic", date = "2024-02-22" }\n'
            % BACKGROUND_VTYPES,
            "calibration_fleet.size",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ncalibration_fleet = { size = 9, policy = "greedy", date = "2024-02-22" }\n'
            % BACKGROUND_VTYPES,
            "calibration_fleet.policy",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ncalibration_fleet = { size = 9, policy = "nm-rl", date = "2024-02-30" }\n'
            % BACKGROUND_VTYPES,
            "calibration_fleet.date",
        ),
        (
            BASE
            + '[traffic]\nmode = "background"\n[background]\nvtypes = "%s"\ncalibration_fleet = { size = 9, policy = "nm-rl", date = "2024-02-22", window = [20, 16] }\n'
            % BACKGROUND_VTYPES,
            "calibration_fleet.window",
        ),
    ],
)
def test_bad_scenario_files_are_one_line_naming_file_and_field(tmp_path, text, message):
    write_scenario(tmp_path, "loop", text)
    with pytest.raises(UsageError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
        read_spec("loop", tmp_path)
    assert "\n" not in str(err.value)


def test_the_shipped_scenarios_resolve():
    names = sorted(p.parent.name for p in SCENARIOS_DIR.glob("*/scenario.toml"))
    assert names == [
        "adlershof",
        "manhattan",
        "manhattan-background",
        "manhattan-fifth-avenue-holiday",
    ], "at most four, by design"
    specs = {name: read_spec(name, SCENARIOS_DIR) for name in names}
    assert specs["manhattan"].traffic == "imposed" and specs["manhattan-background"].traffic == "background"
    assert specs["manhattan-background"].background.calibration_fleet == CalibrationFleet(
        2000, "myopic", "2024-02-22", window=(16, 20)
    )
    bg, closed = (specs[n].background for n in ("manhattan-background", "manhattan-fifth-avenue-holiday"))
    assert (
        bg.calibration_identity()["jam_relief"] == "stall"
        and closed.calibration_identity() == bg.calibration_identity()
    )
    assert all(s.build_owner == "manhattan" for n, s in specs.items() if n.startswith("manhattan"))
    assert specs["adlershof"].build_owner == "adlershof" and specs["adlershof"].city is not None
    assert (
        specs["manhattan-fifth-avenue-holiday"].closures.rationale and specs["manhattan-fifth-avenue-holiday"].rationale
    )


def test_the_fifth_avenue_closure_is_ten_southbound_links(manhattan):
    """The strip along Fifth Avenue between 48th and 57th Street closes its ten links, all heading
    south-west (Fifth Avenue is one-way southbound), and no cross street."""
    sc = build_scenario("manhattan-fifth-avenue-holiday", manhattan.data_dir)
    net = sc.network
    e = sc.closed_edges
    assert len(e) == 10
    assert (net.lat[net.edge_to[e]] < net.lat[net.edge_from[e]]).all() and (
        net.lon[net.edge_to[e]] < net.lon[net.edge_from[e]]
    ).all()
    assert (sc.planning_network.time_s[e] == CLOSED_TIME_S).all() and (sc.network.time_s[e] < 100).all()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["manhattan-fifth-avenue-holiday"], "what-if on calibrated volumes; calibrate the scenario it extends"),
        (["manhattan", "--with-fleet"], "--with-fleet: sumo_scenarios/manhattan/scenario.toml"),
        (["manhattan-background", "--rounds", "0"], "--rounds must be at least 1"),
        (["manhattan-background", "--tolerance", "1.5"], "--tolerance must be a fraction between 0 and 1"),
        (["manhattan-background", "--workers", "0"], "--workers must be at least 1"),
        (["manhattan-background", "--hours", "20-17"], "--hours"),
        (
            ["manhattan-background", "--start-volume", "0"],
            "--start-volume must be a positive number of trips an hour, got 0",
        ),
        (
            ["manhattan-background", "--start-volume", "15000", "--with-fleet"],
            "--start-volume sets where the proxy rounds start",
        ),
        (
            ["manhattan-background", "--start-volume", "15000", "--start-from", "volumes.json"],
            "--start-volume and --start-from both say where the rounds start",
        ),
        (["manhattan-background", "--start-from", "no/volumes.json"], "--start-from no/volumes.json: no such file"),
        (["manhattan-background", "--adopt", "no/volumes.json"], "--adopt no/volumes.json: no such file"),
        (
            ["manhattan-background", "--adopt", "v.json", "--with-fleet"],
            "--adopt stores the file's hours as they were found, without rounds: --with-fleet has nothing",
        ),
        (
            ["manhattan-background", "--adopt", "v.json", "--hours", "8-9"],
            "--adopt stores the file's hours as they were found, without rounds: --hours",
        ),
        (["manhattan", "--adopt", "v.json"], "--adopt: scenario manhattan has no background traffic"),
        (
            ["manhattan-background", "--with-fleet", "--hours", "17-20"],
            "--hours 17-20: sumo_scenarios/manhattan-background/scenario.toml (or what it extends) calibrates with its fleet over clock hours 16-20",
        ),
    ],
)
def test_calibrate_refuses_bad_requests_before_any_sumo_run(manhattan, capsys, argv, message):
    from ridepool_sumo.apps.scenario import main

    assert main(["calibrate", *argv, "--data-dir", str(manhattan.data_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_start_volumes_from_a_stored_calibration(tmp_path):
    """Each hour's proxy volume, and its fleet volume only where the same fleet found it; what is
    not a calibration's volumes.json is one line naming the file (and the hour)."""
    fleet = CalibrationFleet(30, "myopic", "2024-02-22", window=(8, 10)).as_dict()
    doc = {
        "hours": {
            "8": {"volume": 3465.0, "fleet": fleet, "proxy": {"volume": 3150.0}},
            "9": {"volume": 4125.0, "fleet": {**fleet, "size": 40}, "proxy": {"volume": 3938.0}},
            "10": {"volume": 2000.0},
        }
    }
    good = tmp_path / "volumes.json"
    good.write_text(json.dumps(doc))
    assert volumes_from(good, fleet) == ({8: 3150.0, 9: 3938.0, 10: 2000.0}, {8: 3465.0})
    assert volumes_from(good, None) == ({8: 3150.0, 9: 3938.0, 10: 2000.0}, {})
    for text, message in (
        ("{", "not JSON"),
        ('{"hours": [1]}', "not a calibration's volumes.json"),
        ('{"hours": {"8": {}}}', "not a calibration's volumes.json"),
        ('{"hours": {"25": {"volume": 10}}}', "hour 25: a clock hour 0-23"),
        ('{"hours": {"8": {"volume": -1}}}', "hour 8: a clock hour 0-23 with a positive volume"),
    ):
        good.write_text(text)
        with pytest.raises(UsageError, match=re.escape(f"--start-from {good}: {message}")):
            volumes_from(good, fleet)


def test_a_closure_that_cuts_nodes_off_is_refused(grid):
    net = grid.network
    node = int(net.edge_to[0])
    into = tuple(int(net.edge_id[k]) for k in np.flatnonzero(net.edge_to == node))
    with pytest.raises(UsageError, match="cut 1 node"):
        closed_edges([(ClosureSpec(edge_ids=into), "test.toml")], net, None)


# -- trips and the match ----------------------------------------------------------------------------
def test_trips_follow_the_volume_and_avoid_closed_links(grid):
    net = grid.network
    time_s = TravelTimes(net, use_cache=False).time_s
    volume = np.zeros(24)
    volume[8], volume[9] = 600.0, 1200.0
    closed = np.array([0, 1])
    open_edge = np.ones(net.n_edges, bool)
    open_edge[closed] = False
    trips = sample_trips(
        ODModel(even_weights(net.n_nodes), 900.0),
        volume,
        8.5 * 3600,
        10 * 3600,
        net,
        time_s,
        seed=4,
        open_edge=open_edge,
    )
    in_8 = (trips.depart_s < 9 * 3600).sum()
    assert abs(in_8 - 300) < 4 * np.sqrt(300) and abs((len(trips) - in_8) - 1200) < 4 * np.sqrt(1200)
    assert (np.diff(trips.depart_s) >= 0).all() and (trips.origin != trips.dest).all()
    assert not np.isin(trips.from_edge, closed).any() and not np.isin(trips.to_edge, closed).any()
    assert (net.edge_from[trips.from_edge] == trips.origin).all() and (net.edge_to[trips.to_edge] == trips.dest).all()
    again = sample_trips(
        ODModel(even_weights(net.n_nodes), 900.0),
        volume,
        8.5 * 3600,
        10 * 3600,
        net,
        time_s,
        seed=4,
        open_edge=open_edge,
    )
    assert np.array_equal(again.depart_s, trips.depart_s) and np.array_equal(again.to_edge, trips.to_edge)


def test_an_hours_trips_depend_on_its_own_volume_only(grid):
    """Raising 9 h's volume leaves 8 h's and 10 h's trips as they were, and 9 h run alone after a
    warm-up gets the trips 9 h gets in a run over 8-11 h."""
    net = grid.network
    time_s = TravelTimes(net, use_cache=False).time_s
    model = ODModel(even_weights(net.n_nodes), 900.0)
    volume = np.zeros(24)
    volume[8:11] = 400.0
    raised = volume.copy()
    raised[9] *= 1.1

    def hour(trips: Trips, h: int) -> tuple:
        pick = (trips.depart_s >= h * 3600) & (trips.depart_s < (h + 1) * 3600)
        return tuple(np.asarray(column)[pick].tolist() for column in (trips.depart_s, trips.from_edge, trips.to_edge))

    base = sample_trips(model, volume, 8 * 3600, 11 * 3600, net, time_s, seed=4)
    more = sample_trips(model, raised, 8 * 3600, 11 * 3600, net, time_s, seed=4)
    assert hour(base, 8) == hour(more, 8) and hour(base, 10) == hour(more, 10) and hour(base, 9) != hour(more, 9)
    alone = sample_trips(model, volume, 8.5 * 3600, 10 * 3600, net, time_s, seed=4)
    assert hour(alone, 9) == hour(base, 9) and len(hour(alone, 8)[0]) > 0


def test_weighted_quantiles_by_hand():
    """Values 1, 2, 3 with weights 1, 1, 2: cumulative 0.25, 0.5, 1 -> p10 = 1, median = 2, p90 = 3."""
    assert weighted_quantiles(np.array([3.0, 1.0, 2.0]), np.array([2.0, 1.0, 1.0])) == (1.0, 2.0, 3.0)


def test_volume_steps_by_hand():
    """First step: v · m^-3, capped at x1.25 up and /2 down; then the secant through two rounds in log-log."""
    assert next_volume([(1000.0, 0.95)]) == pytest.approx(1000.0 * 0.95**-3)
    assert next_volume([(1000.0, 0.9)]) == pytest.approx(1250.0)
    assert next_volume([(1000.0, 1.1)]) == pytest.approx(1000.0 * 1.1**-3)
    assert next_volume([(1000.0, 1.5)]) == pytest.approx(500.0)
    assert next_volume([(1000.0, 0.9)], max_step=WINDOW_MAX_STEP) == pytest.approx(1100.0)
    assert next_volume([(1000.0, 1.5)], max_step=WINDOW_MAX_STEP) == pytest.approx(1000.0 / 1.25)
    # log m = a + b log v through (1000, 0.8) and (1500, 0.95): the v with m = 1
    b = (np.log(0.95) - np.log(0.8)) / (np.log(1500) - np.log(1000))
    assert next_volume([(1000.0, 0.8), (1500.0, 0.95)]) == pytest.approx(1500.0 * np.exp(-np.log(0.95) / b))


def test_volume_steps_at_the_tipping_point_by_hand():
    """Rounds on both sides of 1: interpolated in log-log between the largest volume too fast
    (1500: 0.93) and the smallest too slow (2000: 1.45); a larger volume that was faster than a
    smaller one (noise): their geometric mean; a falling secant (0.91 then 0.84 at more volume)
    steps by the elasticity instead, upwards."""
    f = np.log(0.93) / (np.log(0.93) - np.log(1.45))
    assert next_volume([(1000.0, 0.92), (1500.0, 0.93), (2000.0, 1.45)]) == pytest.approx(
        np.exp(np.log(1500.0) + f * np.log(2000.0 / 1500.0))
    )
    assert next_volume([(1000.0, 1.2), (1500.0, 0.9)]) == pytest.approx(np.sqrt(1500.0 * 1000.0))
    assert next_volume([(1000.0, 0.91), (1200.0, 0.84)], elasticity=1.0) == pytest.approx(1200.0 / 0.84)


def test_elasticity_by_hand():
    """The proxy rounds' log-log slope seeds the fleet rounds' first step: median = c v^0.8 gives
    0.8; one round, or rounds at one volume, say nothing (1/3); a runaway slope is capped."""
    v = np.array([1000.0, 1400.0, 2000.0])
    assert elasticity_of(list(zip(v, 0.5 * (v / 1000.0) ** 0.8))) == pytest.approx(0.8)
    assert elasticity_of([(1000.0, 0.9)]) == elasticity_of([(1000.0, 0.9), (1000.0, 1.1)]) == pytest.approx(1 / 3)
    assert elasticity_of([(1000.0, 0.5), (1010.0, 1.5)]) == 2.0
    assert next_volume([(1000.0, 0.85)], elasticity=0.8) == pytest.approx(1000.0 * 0.85 ** (-1 / 0.8))


def test_starting_points_by_hand():
    """Stored hours continue their rounds: 20 (within tolerance) is measured at its volume again,
    12 (0.8, 0.95) takes the secant's next step; 22 starts from 20 (two hours away, 17 is five)
    scaled by the first guesses 300 / 600, with 20's fitted elasticity (volumes 1000 -> 2000 moved
    the median 0.5 -> 1.0: slope 1); 3 is nearest to 20 (seven hours round midnight, 12 is nine,
    17 ten); 18, one hour from 17 and 19 (not stored), takes 17; with nothing stored: the first
    guess and 1/3. A given start volume replaces the rule's volume of the hours not stored."""
    first = np.arange(24) * 10.0 + 100.0  # 17 h: 270, 3 h: 130, 18 h: 280
    first[20], first[22] = 600.0, 300.0
    stored = {
        12: {"volume": 1500.0, "history": [[1000.0, 0.8], [1500.0, 0.95]], "round_wall_s": [60.0, 70.0]},
        17: {"volume": 5000.0, "history": [[5000.0, 0.98]], "round_wall_s": [90.0]},
        20: {"volume": 2000.0, "history": [[1000.0, 0.5], [2000.0, 1.0]], "round_wall_s": [50.0, 80.0]},
    }
    start = starting_points(first, stored, range(24), tolerance=0.05)
    assert (
        start.volumes[20] == 2000.0
        and start.history[20] == [(1000.0, 0.5), (2000.0, 1.0)]
        and start.walls[20] == [50.0, 80.0]
    )
    b = np.log(0.95 / 0.8) / np.log(1.5)
    assert start.volumes[12] == pytest.approx(1500.0 * np.exp(-np.log(0.95) / b)) and start.history[12] == [
        (1000.0, 0.8),
        (1500.0, 0.95),
    ]
    assert (
        start.volumes[22] == pytest.approx(2000.0 * 300.0 / 600.0)
        and start.elasticity[22] == pytest.approx(1.0)
        and start.history[22] == []
    )
    assert start.volumes[3] == pytest.approx(2000.0 * 130.0 / 600.0) and start.elasticity[3] == pytest.approx(1.0)
    assert start.volumes[18] == pytest.approx(5000.0 * 280.0 / 270.0) and start.elasticity[18] == pytest.approx(1 / 3)
    fresh = starting_points(first, {}, range(8, 10), tolerance=0.05)
    assert (
        np.array_equal(fresh.volumes, first)
        and fresh.elasticity == {8: 1 / 3, 9: 1 / 3}
        and fresh.history == {8: [], 9: []}
    )
    given = starting_points(
        first, stored, range(10, 23), tolerance=0.05, start_volumes=dict.fromkeys(range(10, 23), 1234.0)
    )
    assert given.volumes[22] == given.volumes[18] == 1234.0 and given.elasticity[22] == pytest.approx(1.0), (
        "a given start, the nearest hour's elasticity"
    )
    assert given.volumes[20] == 2000.0 and given.history[12] == [(1000.0, 0.8), (1500.0, 0.95)], (
        "stored hours go on from their rounds"
    )
    assert given.volumes[23] == first[23], "hours not asked for keep the first guess"
    assert starting_points(first, {}, range(8, 9), tolerance=0.05, start_volumes={8: 99.0}).volumes[8] == 99.0
    some = starting_points(first, stored, range(10, 23), tolerance=0.05, start_volumes={22: 777.0})
    assert some.volumes[22] == 777.0 and some.volumes[18] == pytest.approx(5000.0 * 280.0 / 270.0), (
        "an hour without a given start: the rule"
    )


def test_rounds_keep_each_hour_as_it_finishes(grid):
    """The rounds on a stand-in for SUMO whose links realise (volume / 1000)^0.5 x the data's
    times: hour 8 (starting at 1000) is done in round 1; hour 9 (starting at 640, median 0.8)
    steps x1.25 (the cap up) to 800, then by the secant to 1000. Each hour is kept as soon as it is
    measured: a measure that fails after hour 8 in round 1 leaves hour 8 kept."""
    sc = background_grid(grid)
    settings = VolumeSettings(rounds=3, od_routes=50)
    data = {h: sc.network.hourly_time_s(h) for h in (8, 9)}

    def measure(volumes, hours, on_hour):
        for h in hours:
            on_hour(h, (data[h] * (volumes[h] / 1000.0) ** 0.5, np.ones(sc.network.n_edges), 0.0))

    def result_of(h, history, match, walls, contexts):
        return HourResult(float(history[-1][0]), match, list(history), round_wall_s=list(walls))

    kept: list[dict] = []
    volumes = np.zeros(24)
    volumes[8], volumes[9] = 1000.0, 640.0
    start = StartingPoints(volumes, {8: 0.5, 9: 0.5}, {8: [], 9: []}, {8: [], 9: []})
    results = _rounds(sc, range(8, 10), start, measure, settings, "test", False, result_of, kept.append)
    assert [sorted(k) for k in kept] == [[8], [9], [9], [9]] and [len(k[9].history) for k in kept[1:]] == [1, 2, 3]
    assert results[8].history == [(1000.0, pytest.approx(1.0))]
    assert [v for v, _ in results[9].history] == pytest.approx([640.0, 800.0, 1000.0])

    def failing(volumes, hours, on_hour):
        def dying(h, measured):
            if h == 9:
                raise RuntimeError("SUMO died")
            return on_hour(h, measured)

        measure(volumes, hours, dying)

    kept.clear()
    with pytest.raises(RuntimeError, match="SUMO died"):
        _rounds(sc, range(8, 10), start, failing, settings, "test", False, result_of, kept.append)
    assert [sorted(k) for k in kept] == [[8]] and kept[0][8].history == [(1000.0, pytest.approx(1.0))]


def test_the_free_flow_floor_by_hand(grid, caplog, tmp_path):
    """The data's 09:00 is 0.8 x free flow on every link but the slowest, which takes 100 x (so
    09:00 is no faster in all than the other hours, and free flow stays the daily mean): its
    routes avoid that link, so an empty net realises 1 / 0.8 = 1.25 of them, and the log says
    the hour cannot be met before its rounds; 08:00 at 1.2 x has the floor 1 / 1.2. The floor is
    kept with the hour and shown in the report."""
    sc = background_grid(grid, {8: 1.2})
    hourly = sc.network.hourly_by_column_s.copy()
    col = sc.network.column_of(9)
    slowest = int(np.argmax(hourly[:, col]))
    hourly[:, col] *= 0.8
    hourly[slowest, col] *= 125.0
    sc = dataclasses.replace(sc, network=dataclasses.replace(sc.network, hourly_by_column_s=hourly))
    assert sc.network.hourly_time_s(9).sum() > sc.network.time_s.sum()
    settings = VolumeSettings(rounds=1, od_routes=50)
    data = {h: sc.network.hourly_time_s(h) for h in (8, 9)}
    volumes = np.full(24, 1000.0)
    start = StartingPoints(volumes, {8: 0.5, 9: 0.5}, {8: [], 9: []}, {8: [], 9: []})
    with caplog.at_level("WARNING", logger="ridepool_sumo.apps.calibrate"):
        results = _rounds(
            sc,
            range(8, 10),
            start,
            lambda v, hours, on_hour: [on_hour(h, (data[h], np.ones(sc.network.n_edges), 0.0)) for h in hours],
            settings,
            "test",
            False,
            lambda h, history, match, walls, contexts: HourResult(history[-1][0], match, history),
            lambda done: None,
        )
    assert results[9].match.free_flow_route_median == pytest.approx(1.25)
    assert results[8].match.free_flow_route_median == pytest.approx(1 / 1.2)
    assert [r.message[:13] for r in caplog.records] == ["clock hour 09"]
    doc = {
        "scenario": "grid",
        "settings": dataclasses.asdict(settings),
        "fleet_proxy_trips_per_hour": 0.0,
        "hours": {h: r.as_dict() for h, r in results.items()},
    }
    write_report(doc, tmp_path)
    report = (tmp_path / "report.md").read_text()
    assert f"| {sc.network.n_edges} | 1 | 1,000, 1.00 | 1.25 |" in report and "above 1.10 at 09 h" in report


# -- with SUMO ----------------------------------------------------------------------------------------
def test_calibration_reaches_its_target_and_is_stored(grid):
    """The data's 08:00 is 1.2 x free flow on the grid: the calibrated volume makes SUMO realise it
    (route median within ±10 %); more cars than the first guess are needed."""
    sc = background_grid(grid, {8: 1.2})
    settings = VolumeSettings(rounds=6, warmup_s=900.0, od_routes=200, peak_trips_per_km=140.0)
    result = calibrate_volumes(sc, range(8, 9), settings, progress=False)[8]
    assert abs(result.match.routes[1] - 1.0) <= 0.10, result.history
    assert result.history[0][1] < 0.95  # the first guess was not already there
    assert calibrated_volumes(sc, [8], settings)[8] == result.volume
    report = (background_dir(sc, settings) / "report.md").read_text()
    assert f"| 08 | proxy | {result.volume:,.0f} |" in report
    assert_drawn_png(background_dir(sc, settings) / "hourly_match.png")
    with pytest.raises(UsageError, match="calibrate"):
        calibrated_volumes(sc, [8, 9], settings)
    # adopted on "another machine" (the store gone) from a copy: the same volumes, marked in the report
    copy = background_dir(sc, settings).parent / "copy" / "volumes.json"
    copy.parent.mkdir()
    shutil.copyfile(background_dir(sc, settings) / "volumes.json", copy)
    shutil.rmtree(background_dir(sc, settings))
    assert adopt(sc, copy, settings) == background_dir(sc, settings)
    assert calibrated_volumes(sc, [8], settings)[8] == result.volume and stored_hours(sc, settings)[8]["adopted"][
        "from"
    ] == str(copy)
    report = (background_dir(sc, settings) / "report.md").read_text()
    assert f"| 08 | proxy (adopted) | {result.volume:,.0f} |" in report and f"*Adopted*: stored from `{copy}`" in report
    adopted = stored_hours(sc, settings)
    assert adopt(sc, copy, settings) == background_dir(sc, settings) and stored_hours(sc, settings) == adopted, (
        "adopting it again changes nothing"
    )
    with pytest.raises(
        UsageError,
        match=re.escape(
            f"--adopt {copy}: found for scenario {sc.name} with key {background_key(sc, settings)}, not {sc.name}'s key"
        ),
    ):
        adopt(sc, copy, dataclasses.replace(settings, od_routes=150))
    other = json.loads(copy.read_text())
    other["hours"]["8"]["volume"] *= 2
    copy.write_text(json.dumps(other))
    with pytest.raises(UsageError, match="already holds a calibration of hour.s. 8; remove that folder"):
        adopt(sc, copy, settings)


def test_hours_calibrate_on_their_own_in_parallel(grid):
    """Hours 8-10 (the data's 8:00 at 1.2 x free flow, 10:00 at 1.05 x) calibrated together by two
    workers: each is what it is calibrated alone in one process (an hour is simulated on its own),
    an hour stops once within tolerance while the others go on, and all are stored."""
    sc = background_grid(grid, {8: 1.2, 10: 1.05})
    settings = VolumeSettings(rounds=4, warmup_s=900.0, od_routes=200, peak_trips_per_km=35.0)
    together = calibrate_volumes(sc, range(8, 11), settings, progress=False, workers=2)
    stored = stored_hours(sc, settings)
    assert sorted(stored) == [8, 9, 10] and all(len(v["round_wall_s"]) == len(v["history"]) for v in stored.values())
    for h, r in together.items():
        within = [abs(m - 1.0) <= settings.tolerance for _, m in r.history]
        assert not any(within[:-1]) and (within[-1] or len(r.history) == settings.rounds), (h, r.history)
    assert len({len(r.history) for r in together.values()}) > 1, "the hours stopped after different rounds"
    for h in (8, 10):
        shutil.rmtree(background_dir(sc, settings))  # start afresh, as the first calibration did
        alone = calibrate_volumes(sc, range(h, h + 1), settings, progress=False)[h]
        assert alone.history == together[h].history and alone.volume == together[h].volume


def grid_fleet_run(
    grid, sc, fleet: CalibrationFleet, settings: VolumeSettings, hours: range, calls: list | None = None
):
    """A :data:`~ridepool_sumo.apps.calibrate.measures.FleetRun` of ``fleet`` myopic taxis on the grid
    serving 900 requests an hour over ``hours`` (no drain, as calibrate's runs); ``calls`` collects
    each run's (volumes, the hours it ran before calibrate stopped it)."""
    params = ServiceParams()
    requests, _ = dense_demand(grid, n=900 * len(hours), horizon=3600.0 * len(hours), seed=5)
    requests = requests.assign(t_submit_s=requests["t_submit_s"] + hours.start * 3600.0)
    initial = np.random.default_rng(2).integers(0, grid.network.n_nodes, fleet.size)

    def fleet_run(volumes, run_hours, folder, stop):
        ended = [run_hours.stop * 3600.0]

        def noting_stop(t):
            if stop(t):
                ended[0] = t
                return True
            return False

        tt = TravelTimes(sc.planning_network, use_cache=False)
        backend = SumoBackend(
            calibrated(sc), tt, params, folder, refresh_s=300.0, seed=settings.seed, background_volumes=volumes
        )
        ctl = Controller(backend, make_policy("myopic", params), tt, params, np.zeros(grid.network.n_nodes, np.int32))
        in_run = requests[
            (requests["t_submit_s"] >= run_hours.start * 3600.0) & (requests["t_submit_s"] < run_hours.stop * 3600.0)
        ]
        tables = ctl.run(
            in_run,
            initial,
            run_hours.start * 3600.0,
            run_hours.stop * 3600.0,
            progress=False,
            drain=False,
            stop=noting_stop,
        ).tables
        ran = range(run_hours.start, int(ended[0] // 3600.0))
        assert (tables["requests"]["status"] == "served").sum() > 300 * len(ran)
        if calls is not None:
            calls.append((volumes.copy(), ran))

    return fleet_run


def with_fleet(sc, fleet: CalibrationFleet):
    return dataclasses.replace(sc, background=dataclasses.replace(sc.background, calibration_fleet=fleet))


def test_calibration_with_the_fleet_refines_the_proxys_volume(grid):
    """The proxy of 0 vehicles leaves out the fleet: 60 busy taxis on the road slow the grid, so
    the fleet's rounds find a smaller volume that still realises the data's 1.2 x free flow, store
    it with the fleet and the proxy result; the scenario without the fleet keeps the proxy's
    volume, and one with another fleet refuses it."""
    fleet = CalibrationFleet(60, "myopic", "2024-02-22")
    base = background_grid(grid, {8: 1.2})
    sc = with_fleet(base, fleet)
    settings = VolumeSettings(rounds=6, warmup_s=900.0, od_routes=200, peak_trips_per_km=140.0, seed=1, tolerance=0.03)
    proxy = calibrate_volumes(sc, range(8, 9), settings, progress=False)[8]
    result = calibrate_with_fleet(
        sc, range(8, 9), grid_fleet_run(grid, sc, fleet, settings, range(8, 9)), settings, progress=False
    )[8]
    assert result.history[0][0] == proxy.volume and result.history[0][1] > proxy.match.routes[1] + 0.02, (
        proxy.history,
        result.history,
    )
    assert abs(result.match.routes[1] - 1.0) <= 0.10 and result.volume < proxy.volume, result.history
    record = stored_hours(sc, settings)[8]
    assert (
        record["fleet"] == fleet.as_dict()
        and record["proxy"]["volume"] == proxy.volume
        and len(record["round_wall_s"]) == len(result.history)
    )
    assert (
        calibrated_volumes(sc, [8], settings)[8] == result.volume
        and calibrated_volumes(base, [8], settings)[8] == proxy.volume
    )
    assert "| 08 | fleet 60 myopic 2024-02-22 |" in (background_dir(sc, settings) / "report.md").read_text()
    other = with_fleet(sc, CalibrationFleet(70, "myopic", "2024-02-22"))
    with pytest.raises(UsageError, match="calibrated with its calibration_fleet .* --with-fleet"):
        calibrated_volumes(other, [8], settings)


def test_a_window_steps_its_earliest_hour_not_settled_by_the_rounds_of_its_context():
    """Manhattan's evening peak after two rounds stepped all at once: 16:00 raised 10 % took 17:00
    from 0.953 to 1.124 at one volume. At ±10 % 16:00 is settled; 17:00's round in its present
    context (16:00 at 24,566) is the second alone, so it steps from that one by the fallback slope,
    capped at -20 %, the hours after it hold, and it is then pending without a round at its new
    volume: nothing steps until a round measures it. At ±5 % 16:00 steps first, by the secant
    through both its rounds (capped at +10 %)."""
    history = {
        16: [(22333.0, 0.870), (24566.0, 0.931)],
        17: [(21548.0, 0.953), (21548.0, 1.124)],
        18: [(24035.0, 1.116), (21850.0, 1.516)],
        19: [(20500.0, 1.922), (18636.0, 2.031)],
    }
    contexts = {
        16: [[], []],
        17: [[22333.0], [24566.0]],
        18: [[22333.0, 21548.0], [24566.0, 21548.0]],
        19: [[22333.0, 21548.0, 24035.0], [24566.0, 21548.0, 21850.0]],
    }
    hours, elasticity = range(16, 20), dict.fromkeys(history, 1.0 / 3.0)
    volumes = np.zeros(24)
    volumes[16:20] = [v[-1][0] for v in history.values()]
    assert in_context(volumes, history[17], contexts[17], hours, 17) == [(21548.0, 1.124)]
    assert in_context(volumes, history[16], contexts[16], hours, 16) == history[16]
    pending = unsettled(volumes, history, contexts, hours, 0.10)
    assert pending == [17, 18, 19]
    window = volumes.copy()
    step_window(window, history, contexts, hours, pending, elasticity, WINDOW_MAX_STEP)
    assert window[17] == pytest.approx(21548.0 / 1.25) and (window[[16, 18, 19]] == volumes[[16, 18, 19]]).all()
    again = window.copy()
    step_window(
        again, history, contexts, hours, unsettled(again, history, contexts, hours, 0.10), elasticity, WINDOW_MAX_STEP
    )
    assert (again == window).all(), "17:00 has no round at its new volume yet"
    strict = volumes.copy()
    step_window(
        strict, history, contexts, hours, unsettled(strict, history, contexts, hours, 0.05), elasticity, WINDOW_MAX_STEP
    )
    assert strict[16] == pytest.approx(24566.0 * 1.1) and (strict[17:20] == volumes[17:20]).all()


@pytest.mark.slow
def test_calibration_over_a_window_settles_its_hours_in_order(grid):
    """With the fleet's window 8-10 a round is one run from 08:00 that stops at the end of the
    first hour outside the tolerance (read from SUMO's edgeData mid-run) and goes on past an hour
    within it: the first measures 08 only, and only the hour a round ends with steps, by at most
    10 %, once measured outside the tolerance; an hour measured again at the volumes it drove
    repeats its median (its trips are its own); each hour is stored with every round's context;
    a second call continues the stored rounds; the window is the only span it calibrates, and a
    run reads its volumes only within it and only for the same window. (Slow, ~50 s: the rounds are real controller runs of a two-hour window with background traffic.)"""
    fleet = CalibrationFleet(30, "myopic", "2024-02-22", window=(8, 10))
    sc = with_fleet(background_grid(grid, {8: 1.2, 9: 1.25}), fleet)
    settings = VolumeSettings(rounds=3, warmup_s=900.0, od_routes=200, peak_trips_per_km=140.0, seed=1, tolerance=0.03)
    calibrate_volumes(sc, range(8, 10), settings, progress=False, workers=2)
    settings = dataclasses.replace(settings, rounds=2, tolerance=0.01)  # 08 with the fleet at the proxy's volume: 0.973
    with pytest.raises(UsageError, match="runs clock hours 8-10 as one window"):
        calibrate_with_fleet(
            sc, range(8, 9), grid_fleet_run(grid, sc, fleet, settings, range(8, 9)), settings, progress=False
        )
    calls: list = []
    first = calibrate_with_fleet(
        sc, range(8, 10), grid_fleet_run(grid, sc, fleet, settings, range(8, 10), calls), settings, progress=False
    )
    assert calls[0][1] == range(8, 9) and all(hours.start == 8 for _, hours in calls)
    assert len(first[8].history) == len(calls) and len(first.get(9, HourResult(0, None, [])).history) == sum(
        h.stop == 10 for _, h in calls
    )
    settings = dataclasses.replace(settings, rounds=4)
    more: list = []
    again = calibrate_with_fleet(
        sc, range(8, 10), grid_fleet_run(grid, sc, fleet, settings, range(8, 10), more), settings, progress=False
    )
    assert again[8].history[: len(calls)] == first[8].history and len(again[8].history) == len(calls) + len(more)
    runs = calls + more
    assert any(h.stop == 10 for _, h in runs), "08 settled and the rounds went on to 09"
    stored = stored_hours(sc, settings)
    medians = {h: iter(stored[h]["history"]) for h in (8, 9)}
    seen: dict = {}
    for i, (volumes, run_hours) in enumerate(runs):
        for h in run_hours:
            v, m = next(medians[h])
            assert v == volumes[h]
            if (h, tuple(volumes[8 : h + 1])) in seen:
                assert m == seen[h, tuple(volumes[8 : h + 1])], "measured again at the same volumes"
            seen[h, tuple(volumes[8 : h + 1])] = m
            if h + 1 < run_hours.stop:
                assert abs(m - 1.0) <= settings.tolerance, (
                    i,
                    h,
                    m,
                    "the run goes on past an hour within the tolerance only",
                )
            elif h < 9:
                assert abs(m - 1.0) > settings.tolerance, (
                    i,
                    h,
                    m,
                    "the run stops at the first hour outside the tolerance",
                )
        if i + 1 < len(runs):
            moved = [h for h in (8, 9) if runs[i + 1][0][h] != volumes[h]]
            assert moved in ([], [run_hours.stop - 1]), (i, moved, run_hours)
            assert all(
                -np.log(WINDOW_MAX_STEP[1]) - 1e-9
                <= np.log(runs[i + 1][0][h] / volumes[h])
                <= np.log(WINDOW_MAX_STEP[0]) + 1e-9
                for h in moved
            )
            assert all(abs(seen[h, tuple(volumes[8 : h + 1])] - 1.0) > settings.tolerance for h in moved)
    assert stored[9]["contexts"] == [[v[8]] for v, h in runs if h.stop == 10] and stored[8]["contexts"] == [[]] * len(
        runs
    )
    assert stored[9]["fleet"] == {**fleet.as_dict(), "window": [8, 10]}
    assert (
        "| 09 | fleet 30 myopic 2024-02-22 over 08-10 h |" in (background_dir(sc, settings) / "report.md").read_text()
    )
    assert calibrated_volumes(sc, [8, 9], settings)[9] == stored[9]["volume"] == runs[-1][0][9]
    with pytest.raises(UsageError, match="calibrated over clock hours 8-10 .* hour.s. 10 too"):
        calibrated_volumes(sc, [8, 9, 10], settings)
    with pytest.raises(UsageError, match="with its calibration_fleet"):
        calibrated_volumes(with_fleet(sc, CalibrationFleet(30, "myopic", "2024-02-22")), [8], settings)
    # another store (other OD routes: another key) started from this one's volumes.json, as on a new machine
    proxy_starts, fleet_starts = volumes_from(background_dir(sc, settings) / "volumes.json", stored[9]["fleet"])
    assert fleet_starts == {h: stored[h]["volume"] for h in (8, 9)} and proxy_starts == {
        h: stored[h]["proxy"]["volume"] for h in (8, 9)
    }
    elsewhere = dataclasses.replace(settings, od_routes=150, rounds=1)
    proxied = calibrate_volumes(sc, range(8, 10), elsewhere, progress=False, workers=2, start_volumes=proxy_starts)
    assert {h: r.history[0][0] for h, r in proxied.items()} == proxy_starts
    started: list = []
    calibrate_with_fleet(
        sc,
        range(8, 10),
        grid_fleet_run(grid, sc, fleet, elsewhere, range(8, 10), started),
        elsewhere,
        progress=False,
        start_volumes=fleet_starts,
    )
    assert [started[0][0][h] for h in (8, 9)] == [fleet_starts[8], fleet_starts[9]]


@pytest.fixture(
    scope="module",
    params=[400.0, 10000.0],
    ids=["free-flowing", "jammed"],
)
def closed_background_run(grid, tmp_path_factory, request):
    """20 minutes on the grid with 400 background trips an hour (no jams), or 10,000 (jams, ended
    by the stall rule), one street link pair closed."""
    net = grid.network
    interior = np.flatnonzero(np.bincount(net.edge_from, minlength=net.n_nodes) == 4)
    a = int(np.flatnonzero(np.isin(net.edge_from, interior) & np.isin(net.edge_to, interior))[0])
    pair = np.flatnonzero(
        ((net.edge_from == net.edge_from[a]) & (net.edge_to == net.edge_to[a]))
        | ((net.edge_from == net.edge_to[a]) & (net.edge_to == net.edge_from[a]))
    )
    volume = request.param
    sc = background_grid(grid, closed=tuple(int(net.edge_id[k]) for k in pair))
    out = tmp_path_factory.mktemp("background_run")
    params = ServiceParams()
    tt = TravelTimes(sc.planning_network, use_cache=False)
    backend = SumoBackend(calibrated(sc), tt, params, out, refresh_s=300.0, background_volumes=np.full(24, volume))
    requests, initial = dense_demand(grid, n=30, horizon=900.0)
    ctl = Controller(backend, make_policy("myopic", params), tt, params, np.zeros(net.n_nodes, np.int32))
    requests = requests.assign(t_submit_s=requests["t_submit_s"] + 3600.0)
    tables = ctl.run(requests, np.asarray(initial), 3600.0, 3600.0 + 1200.0, progress=False).tables
    return sc, tt, tables, out, backend


@pytest.mark.slow
def test_event_checks_hold_with_background_traffic(closed_background_run):
    """Slow, ~40 s in its fixture: an hour of background traffic and taxis on the grid, free-flowing and jammed; the other background-run tests share it."""
    sc, _, tables, out, backend = closed_background_run
    result = audit_books(tables, ServiceParams().capacity, out)
    assert result["passed"], failed_checks(result)
    assert (tables["requests"]["status"] == "served").sum() >= (20 if backend.background_trips < 1000 else 10), (
        "of 30 (fewer in the jams)"
    )
    assert backend.background_trips > 100 and backend.traffic_stats["background"]["trips_finished"] > 50
    removed = sum(
        e.get("vaporized") == "traci"
        for e in ET.parse(out / "tripinfo.xml").getroot().iter("tripinfo")
        if e.get("id").startswith(BACKGROUND_PREFIX)
    )
    relief = dataclasses.asdict(backend.jams.counts)
    assert (
        removed
        == backend.traffic_stats["background_dropped"]["standing"]
        + relief["removed"]
        + relief["removed_for_background"]
    ), "SUMO's removals are all ours"
    assert (relief["removed_for_background"] > 0) == (backend.background_trips > 1000), (
        "the stall rule ends the background's jams, and only jams",
        relief,
    )


def test_background_trip_statistics_by_hand(tmp_path):
    """Trips departing in the window only, taxis left out, unfinished ones (SUMO: arrival -1,
    vaporized at the end) and removed ones (vaporized by TraCI, arrival = removal) counted but not
    timed (mean, median, p90), and the same by departure hour."""
    b = BACKGROUND_PREFIX
    trips = [
        (f"{b}0", 3500, 3600, 100, 10, ""),
        (f"{b}1", 3700, 3800, 100, 10, ""),
        (f"{b}2", 7100, -1, 5, 50, "end"),
        (f"{b}3", 7300, 7600, 300, 30, ""),
        (f"{b}4", 3800, 9000, 5200, 5000, "traci"),
        ("v0", 3700, 4000, 300, 0, ""),
    ]
    rows = "".join(
        f'<tripinfo id="{i}" depart="{d}" arrival="{a}" duration="{u}" timeLoss="{t}" routeLength="1000" vaporized="{x}"/>'
        for i, d, a, u, t, x in trips
    )
    (tmp_path / "tripinfo.xml").write_text(f"<tripinfos>{rows}</tripinfos>")
    bg = traffic_statistics(tmp_path, (3600.0, 7400.0))["background"]
    assert (
        bg["trips_departed"],
        bg["trips_finished"],
        bg["trips_removed"],
        bg["mean_duration_s"],
        bg["mean_time_loss_s"],
    ) == (4, 2, 1, 200.0, 20.0)
    assert (bg["median_duration_s"], bg["p90_duration_s"]) == pytest.approx((200.0, 100.0 + 0.9 * 200.0)), (
        "of the finished 100 and 300 s"
    )
    hours = bg["by_depart_hour"]
    assert sorted(hours) == ["01", "02"]
    assert (
        hours["01"]["trips_departed"],
        hours["01"]["trips_finished"],
        hours["01"]["trips_removed"],
        hours["01"]["mean_duration_s"],
    ) == (3, 1, 1, 100.0)
    assert (
        hours["02"]["trips_departed"],
        hours["02"]["trips_finished"],
        hours["02"]["trips_removed"],
        hours["02"]["mean_time_loss_s"],
    ) == (1, 1, 0, 30.0)


def test_a_closure_is_respected_by_every_route(closed_background_run):
    """No vehicle (SUMO's edgeData) and no taxi (its FCD) ever enters a closed link, and no path the
    planner plans uses one."""
    sc, tt, _, out, _ = closed_background_run
    closed = set(sc.closed_edges.tolist())
    ((realised, entered, _),) = read_edgedata(out / "edgedata.xml", sc.sumo_edge_ids).values()
    assert entered.sum() > 200 and entered[sc.closed_edges].sum() == 0
    fcd = pd.read_parquet(out / "fcd.parquet")
    assert set(fcd["vehicle"].unique()) <= set(range(3)), "the FCD output is the fleet's only"
    assert not fcd["edge"].isin([sc.sumo_edge_ids[e] for e in closed]).any()
    net = sc.network
    pairs = {(int(net.edge_from[e]), int(net.edge_to[e])) for e in closed}
    for a in range(net.n_nodes):
        for b in range(net.n_nodes):
            if a != b:
                path = tt.path(a, b)
                assert not pairs & set(zip(path[:-1], path[1:]))


def test_the_study_table_matches_a_background_run_against_the_data_as_by_hand(closed_background_run, tmp_path):
    """The report's realised-vs-data row of a run (``collect.realised_vs_data``) against the obvious
    computation from its edgeData: per hour, the routes' realised (free flow where nobody drove)
    over data time, and the edges' ratio weighted by the vehicles that entered them."""
    sc, tt, _, out, _ = closed_background_run
    net = sc.network
    routes = random_od_routes(TravelTimes(net, net.hourly_time_s(1)), 40, np.random.default_rng(0), sc.turns())
    by_hour = realised_vs_data(out / "edgedata.xml", sc, lambda hour: routes)
    assert list(by_hour) == ["01"], "the run's edgeData interval starts at 3600 s"
    ((realised, entered, _),) = read_edgedata(out / "edgedata.xml", sc.sumo_edge_ids).values()
    target, free = net.hourly_time_s(1), free_flow_times(sc)
    per_route = []
    for route in routes:
        driven = sum(realised[e] if np.isfinite(realised[e]) and entered[e] > 0 else free[e] for e in route)
        per_route.append(driven / sum(target[e] for e in route))
    seen = [e for e in range(net.n_edges) if np.isfinite(realised[e]) and entered[e] > 0]
    order = sorted(seen, key=lambda e: realised[e] / target[e])
    weights = np.cumsum([entered[e] for e in order]) / sum(entered[e] for e in order)
    edge_median = (
        realised[order[int(np.searchsorted(weights, 0.5))]] / target[order[int(np.searchsorted(weights, 0.5))]]
    )
    p10, median, p90, e10, e50, e90 = by_hour["01"]
    assert median == pytest.approx(np.median(per_route)) and p10 <= median <= p90
    assert (p10, p90) == pytest.approx(tuple(np.quantile(per_route, [0.1, 0.9])))
    assert e10 <= e50 <= e90 and e50 == pytest.approx(edge_median)
    # SUMO closing after a drain may write a last interval of one second with no edge in it
    closed = tmp_path / "edgedata.xml"
    text = (out / "edgedata.xml").read_text().replace("</meandata>", "")
    closed.write_text(text + '    <interval begin="7200.00" end="7201.00" id="traffic"/>\n</meandata>\n')
    assert realised_vs_data(closed, sc, lambda hour: routes) == by_hour


def test_a_drive_observed_on_a_route_that_changed_starts_over(closed_background_run):
    """A taxi's route can change between two steps without the controller (a gridlock relief sends
    it around the block): its route index may then lie beyond the route the drive was booked on
    (a run at 20,000 background trips an hour failed so in its drain). Nothing is booked, and the
    drive starts over."""
    sc, *_, backend = closed_background_run
    times = backend.times
    route = np.array([0, 1, 2])
    n = len(times.drives.index)
    edge, lane_pos, served = np.full(n, 5), np.full(n, 20.0), np.zeros(n, np.bool_)
    vids = [f"v{v}" for v in range(n)]
    seen = times._seen_real.copy()
    for index in (len(route), 2):  # past the booked route's end; on another edge than the booked route's
        times.drives.begin(0, route, 1, 10.0, 100.0)
        times.observe_drives(np.array([0]), vids, edge, lane_pos, np.full(n, index), 130.0, served)
        assert times.drives.index[0] == -1 and np.array_equal(times._seen_real, seen)


def test_stopping_taxis_pull_over(closed_background_run):
    """SUMO's taxi stops are parking stops (off the lane): background cars pass a dwelling taxi."""
    _, _, _, out, _ = closed_background_run
    stops = list(ET.parse(out / "stopinfo.xml").getroot().iter("stopinfo"))
    assert stops and all(el.get("parking") in ("1", "true") for el in stops)  # 1: off-road parking


def test_the_warm_up_drives_at_the_windows_first_hour():
    """Window from 17:00 after a 30 min warm-up: 16:30-17:00 uses 17:00's volume; a window from
    17:20 warms up within hour 17 itself, and nothing changes."""
    from ridepool_sumo.traffic.trips import with_warmup

    v = np.arange(24, dtype=float) * 100
    warm = with_warmup(v, 16.5 * 3600, 17 * 3600)
    assert warm[16] == 1700.0 and warm[17] == 1700.0 and warm[15] == 1500.0 and v[16] == 1600.0
    assert np.array_equal(with_warmup(v, 17 * 3600 + 200, 17 * 3600 + 1200), v)


CALIBRATE_IN_A_CHILD = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[2])
from helpers import BACKGROUND_VTYPES, background_grid, calibrated
from conftest import VTYPES
from ridepool_sumo.apps.calibrate.rounds import calibrate_volumes
from ridepool_sumo.scenario import scenario_from_net
from ridepool_sumo.sumo_io.command import grid_net
from ridepool_sumo.traffic.volumes import VolumeSettings
folder = Path(sys.argv[1])
net = folder / "grid.net.xml"
if not net.exists():
    grid_net(net)
sc = calibrated(background_grid(scenario_from_net(net, VTYPES), {8: 1.2, 10: 1.05}))
settings = VolumeSettings(rounds=4, warmup_s=900.0, od_routes=200, peak_trips_per_km=35.0)
calibrate_volumes(sc, range(8, 11), settings, progress=False, workers=1)
"""


def stored_rounds_in(folder):
    """Each stored hour's rounds (volume, median) in the one store under ``folder``."""
    stores = [p for p in folder.rglob("volumes.json") if not any(is_staging(q) for q in p.parents)]
    if not stores:
        return {}
    hours = json.loads(stores[0].read_text()).get("hours", {})
    return {h: [tuple(r) for r in v["history"]] for h, v in hours.items()}


@pytest.mark.slow
def test_calibrating_again_measures_nothing_it_has_measured(tmp_path):
    """A calibration interrupted anywhere is resumed by calling it again; so a call after a whole
    calibration (the interruption at its very end) must find every hour done and measure nothing.
    (Slow, ~30 s: two calibrations of three hours in a child process.)"""
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    cmd = [sys.executable, "-c", CALIBRATE_IN_A_CHILD, str(tmp_path), str(Path(__file__).parent)]
    first = subprocess.run(cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    whole = stored_rounds_in(tmp_path)
    assert sorted(whole) == ["10", "8", "9"]
    again = subprocess.run(cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert stored_rounds_in(tmp_path) == whole


@pytest.mark.slow
def test_a_calibration_killed_anywhere_resumes_without_losing_or_repeating_rounds(tmp_path):
    """``kill -9`` at a random moment (printed on failure), then the same call again: every round
    stored before the kill is kept as it was, an hour stored within the tolerance is not measured
    again, and no hour gets more than ``--rounds`` in all. (Slow, ~40 s: a calibration of three
    hours in a child process, killed and resumed.)"""
    import random
    import signal
    import time

    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    cmd = [sys.executable, "-c", CALIBRATE_IN_A_CHILD, str(tmp_path), str(Path(__file__).parent)]
    subprocess.run(  # the grid's speed calibration first (once per folder), so that the kill falls among the rounds
        [*cmd[:2], CALIBRATE_IN_A_CHILD.strip().rsplit("\n", 1)[0], *cmd[3:]],  # all but its last line
        cwd=PROJECT_ROOT,
        env=env,
        check=True,
        timeout=300,
    )
    delay = random.uniform(2.0, 12.0)
    child = subprocess.Popen(cmd, cwd=PROJECT_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    child.send_signal(signal.SIGKILL)
    child.wait()
    before = stored_rounds_in(tmp_path)
    again = subprocess.run(cmd, cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    after = stored_rounds_in(tmp_path)
    assert sorted(after) == ["10", "8", "9"], delay
    for hour, rounds in before.items():
        assert after[hour][: len(rounds)] == rounds, (delay, hour, rounds, after[hour])
        if abs(rounds[-1][1] - 1.0) <= VolumeSettings().tolerance:
            assert after[hour] == rounds, (delay, hour, "settled before the kill, measured again")
    assert all(len(r) <= 4 for r in after.values()), (delay, after)
