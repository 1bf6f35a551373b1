"""Offline learning: episodes, n-step TD (by hand and against Algorithm 1 literally), NM-RL, λ, plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import assert_drawn_png, candidates, line_network, nm_rl_with, requests_frame

from ridepool_sumo.apps.estimate_lambda import lambda_from_assignments
from ridepool_sumo.apps.learn import DEFAULT_BACKEND, DEFAULT_FLEET, DEFAULT_POLICY, build_parser, default_dates
from ridepool_sumo.apps.plot import plot_value_maps
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.learning.dates import LEARNING_DATES
from ridepool_sumo.learning.episodes import Episodes, episodes_from_events, episodes_from_fcd
from ridepool_sumo.learning.td import TDConfig, ValueTable, learn_day, n_step_returns
from ridepool_sumo.learning.values_io import SHIPPED_VALUES, load_values, save_values
from ridepool_sumo.network import TravelTimes
from ridepool_sumo.policies import make_policy
from ridepool_sumo.sim.controller import Controller
from ridepool_sumo.sim.static_backend import StaticBackend
from ridepool_sumo.sim.sumo.backend import SumoBackend
from ridepool_sumo.sim.sumo.statistics import fcd_nodes


def test_n_step_returns_by_hand():
    """γ = 0.5, n = 2, V(k, 0) = k; rewards 1, 0, 2, 1, 0, 3 in intervals 0..5 (the day's end)."""
    ep = Episodes(zone=np.zeros((1, 6), np.int16), reward=np.array([[1, 0, 2, 1, 0, 3]]))
    value = np.arange(6, dtype=float)[:, None]
    g = n_step_returns(ep, value, n=2, gamma=0.5)[0]
    # G_k = r_k + 0.5 r_{k+1} + 0.25 V(k+2); no bootstrap past interval 5, rewards truncated there
    assert g == pytest.approx([1 + 0 + 0.25 * 2, 0 + 1.0 + 0.25 * 3, 2 + 0.5 + 0.25 * 4, 1 + 0 + 0.25 * 5, 0 + 1.5, 3])
    # n larger than what remains: G_0 = 1 + 0 + 0.25*2 + 0.125*1 + 0 + 0.03125*3
    assert n_step_returns(ep, value, n=10, gamma=0.5)[0, 0] == pytest.approx(1.71875)


def test_episode_ending_early_truncates_at_its_last_state():
    ep = Episodes(zone=np.array([[0, 0, 0, -1, -1, -1]], np.int16), reward=np.array([[1, 1, 1, 0, 0, 0]]))
    g = n_step_returns(ep, np.full((6, 1), 100.0), n=2, gamma=0.5)[0]
    assert g[:3] == pytest.approx([1 + 0.5 + 0.25 * 100, 1 + 0.5, 1])  # bootstraps only into interval 2
    assert np.isnan(g[3:]).all()


def test_a_gap_in_the_samples_stops_the_bootstrap_but_not_the_rewards():
    """Zone -1 at interval 2 (no sample there), states again at 3: with n = 2, G_0 = r_0 + γ r_1 and
    no γ² V(S_2); G_1 = r_1 + γ r_2 + γ² V(S_3) = 1 + 0 + 0.25 · 100."""
    ep = Episodes(zone=np.array([[0, 0, -1, 0]], np.int16), reward=np.array([[1, 1, 0, 1]]))
    g = n_step_returns(ep, np.full((4, 1), 100.0), n=2, gamma=0.5)[0]
    assert g[[0, 1, 3]] == pytest.approx([1.5, 26.0, 1.0]) and np.isnan(g[2])


def test_a_vehicle_without_any_state_has_no_returns():
    ep = Episodes(zone=np.array([[-1, -1, -1], [0, 0, 0]], np.int16), reward=np.array([[5, 5, 5], [1, 1, 1]]))
    g = n_step_returns(ep, np.ones((3, 1)), n=1, gamma=0.5)
    assert np.isnan(g[0]).all() and g[1] == pytest.approx([1.5, 1.5, 1.0])


def test_interval_of_clips_to_the_day():
    """300 s intervals: before midnight -> 0, the day's last second -> 287, past the day -> 287."""
    table = ValueTable.zeros(1)
    assert table.interval_of([-5.0, 0.0, 299.9, 300.0, 86_399.0, 86_400.0, 1e6]).tolist() == [0, 0, 0, 1, 287, 287, 287]
    table.value[287, 0], table.value[0, 0] = 7.0, 3.0
    assert table.lookup([1e6, -1.0], [0, 0]).tolist() == [7.0, 3.0]


@pytest.mark.parametrize("n_intervals", [287, 289])
def test_learn_day_refuses_episodes_of_another_length(n_intervals):
    ep = Episodes(np.zeros((1, n_intervals), np.int16), np.zeros((1, n_intervals)), "d")
    with pytest.raises(ValueError, match="intervals"):
        learn_day(ValueTable.zeros(2), ep)


@pytest.mark.parametrize("zone", [2, 3])
def test_learn_day_refuses_zones_outside_the_table(zone):
    ep = Episodes(np.full((1, 288), zone, np.int16), np.zeros((1, 288)), "d")
    with pytest.raises(ValueError, match="outside the table"):
        learn_day(ValueTable.zeros(2), ep)


def test_incremental_mean_across_two_days():
    cfg = TDConfig(n=1, gamma=0.9, n_intervals=2)
    table = ValueTable.zeros(1, cfg)
    # day 1: two vehicles in state (0, 0) with returns 2 and 4; in (1, 0) with 2 and 0
    learn_day(table, Episodes(np.zeros((2, 2), np.int16), np.array([[2, 2], [4, 0]]), "d1"))
    assert table.value[0, 0] == pytest.approx(3.0) and table.count[0, 0] == 2
    assert table.value[1, 0] == pytest.approx(1.0)
    # day 2: one vehicle, G_0 = 1 + 0.9 * V(1, 0) = 1.9 -> V(0, 0) = (2*3 + 1.9) / 3
    learn_day(table, Episodes(np.zeros((1, 2), np.int16), np.array([[1, 0]]), "d2"))
    assert table.value[0, 0] == pytest.approx((6 + 1.9) / 3) and table.count[0, 0] == 3
    assert table.days == ["d1", "d2"]


def algorithm_1(days: list[Episodes], n_zones: int, cfg: TDConfig) -> np.ndarray:
    """The paper's Algorithm 1, literally: loop intervals, then vehicles, update one at a time."""
    V = np.zeros((cfg.n_intervals, n_zones))
    N = np.zeros((cfg.n_intervals, n_zones))
    for ep in days:
        last = [max((k for k in range(ep.n_intervals) if ep.zone[v, k] >= 0), default=-1) for v in range(ep.n_vehicles)]
        for t in range(ep.n_intervals):
            for v in range(ep.n_vehicles):
                z = ep.zone[v, t]
                if z < 0:
                    continue
                G = sum(cfg.gamma**i * ep.reward[v, t + i] for i in range(cfg.n) if t + i <= last[v])
                if t + cfg.n <= last[v]:
                    G += cfg.gamma**cfg.n * V[t + cfg.n, ep.zone[v, t + cfg.n]]
                N[t, z] += 1
                V[t, z] += (G - V[t, z]) / N[t, z]
    return V


def test_vectorized_td_equals_algorithm_1_on_random_days():
    rng = np.random.default_rng(5)
    cfg = TDConfig(n=4, gamma=0.8, n_intervals=30)
    days = []
    for d in range(3):
        zone = rng.integers(0, 5, (12, 30)).astype(np.int16)
        for v in range(12):  # some vehicles start late or stop early
            zone[v, : rng.integers(0, 5)] = -1
            zone[v, 30 - rng.integers(0, 5) :] = -1
        days.append(Episodes(zone, rng.poisson(0.7, (12, 30)), f"d{d}"))
    table = ValueTable.zeros(5, cfg)
    for ep in days:
        learn_day(table, ep)
    assert np.allclose(table.value, algorithm_1(days, 5, cfg))


def tiny_run():
    """Line 0-1-2-3 (100 s per hop), one vehicle at node 0, zones {0,1} -> 0 and {2,3} -> 1.

    A (10 s, 2 -> 0) is assigned at 30: the taxi reaches node 2 at 230, leaves at 290 and is
    heading for node 1 at 300. B (400 s, 3 -> 1) is assigned at 420, after the drop-off of A at node
    0 (490-550): at 600 the taxi heads for node 1; at 900 it dwells at node 3 (850-910).
    """
    travel = TravelTimes(line_network(100.0), use_cache=False)
    params = ServiceParams()
    node_zone = np.array([0, 0, 1, 1], dtype=np.int32)
    ctl = Controller(StaticBackend(travel, params), make_policy("myopic", params), travel, params, node_zone)
    return ctl.run(requests_frame([10.0, 400.0], [2, 3], [0, 1]), np.array([0]), 0.0, 900.0, progress=False).tables


def test_episodes_of_a_tiny_known_run():
    ep = episodes_from_events(tiny_run(), interval_s=300.0, n_intervals=4)
    assert ep.zone.tolist() == [[0, 0, 0, 1]]
    assert ep.reward.tolist() == [[1, 1, 0, 0]]


def test_sumo_fcd_and_events_give_the_same_episodes(grid, tmp_path):
    params = ServiceParams()
    net = grid.network
    travel = TravelTimes(net, use_cache=False)
    node_zone = (net.x_m > np.median(net.x_m)).astype(np.int32)  # west / east halves
    rng = np.random.default_rng(2)
    n = 12
    o = rng.integers(0, net.n_nodes, n)
    requests = requests_frame(np.sort(rng.uniform(0, 900, n)), o, (o + 7) % net.n_nodes)
    backend = SumoBackend(grid, travel, params, tmp_path, plan_times="static")
    tables = (
        Controller(backend, make_policy("myopic", params), travel, params, node_zone)
        .run(requests, np.array([0, 20]), 0.0, 900.0, progress=False)
        .tables
    )
    from_events = episodes_from_events(tables, interval_s=300.0, n_intervals=6)
    fcd = pd.read_parquet(tmp_path / "fcd.parquet")
    from_fcd = episodes_from_fcd(
        fcd, fcd_nodes(grid, fcd), tables["assignments"], node_zone, 2, interval_s=300.0, n_intervals=6
    )
    assert from_events == from_fcd
    assert (from_fcd.zone[:, :4] >= 0).all() and from_fcd.reward.sum() == len(tables["assignments"])
    # the 30 s samples agree too, not only the interval starts
    pos = tables["positions"]
    fcd_zone = node_zone[fcd_nodes(grid, fcd)]
    merged = pos.merge(fcd.assign(fcd_zone=fcd_zone)[["t_s", "vehicle", "fcd_zone"]], on=["t_s", "vehicle"])
    assert len(merged) >= 0.9 * len(pos) and (merged["zone"] == merged["fcd_zone"]).all()


def test_nm_rl_prefers_the_higher_value_end_state_when_costs_tie():
    values = np.zeros((288, 2))
    values[:, 1] = 2.0  # zone 1 is worth more at every time
    policy = nm_rl_with(values, np.array([0, 1]))
    cand = candidates(end_node_after=np.array([0, 1]))  # same costs; vehicle 1 ends in zone 1
    assert policy.choose(cand, now=0.0) == 1
    # future gain = γ^2 V(S') - γ^0 V(S): end after 600 s = interval 2; before: idle, now
    future, cost_gain = policy.evaluate(cand, 0.0)
    assert future == pytest.approx([0.0, 0.81 * 2.0]) and cost_gain == pytest.approx([-100.0, -100.0])


def test_nm_rl_prefers_the_cheaper_insertion_when_values_tie():
    policy = nm_rl_with(np.ones((288, 1)), np.array([0]))
    cand = candidates(cost_after=np.array([150.0, 90.0, 120.0]))
    assert policy.choose(cand, now=0.0) == 1
    assert policy.decision_record()["candidates_cost_gain_sum"] == pytest.approx(-360.0)


def test_lambda_estimate_is_the_ratio_of_means():
    df = pd.DataFrame(
        {
            "n_candidates": [2, 3],
            "candidates_future_gain_sum": [-0.4, -0.6],
            "candidates_cost_gain_sum": [-100.0, -150.0],
        }
    )
    lam, future, cost, n = lambda_from_assignments(df)
    assert n == 5 and future == pytest.approx(-0.2) and cost == pytest.approx(-50.0) and lam == pytest.approx(0.004)
    with pytest.raises(ValueError, match="nm-rl"):
        lambda_from_assignments(df.drop(columns="candidates_cost_gain_sum"))


def test_values_roundtrip_and_heatmaps(tmp_path, zones):
    table = ValueTable.zeros(69)
    table.value[:] = np.random.default_rng(0).uniform(0, 3, table.value.shape)
    table.days.append("2024-02-01")
    save_values(table, tmp_path / "v", {"fleet": 1}, zones.location_id)
    back, manifest = load_values(tmp_path / "v")
    assert np.array_equal(back.value, table.value) and manifest["fleet"] == 1 and back.days == ["2024-02-01"]
    files = plot_value_maps(back, zones, [8, 18], tmp_path / "plots")
    assert [f.name for f in files] == ["values_08_18.png", "values_0800.png", "values_1800.png"]
    for f in files:
        assert_drawn_png(f, min_colours=10)  # a heatmap: many shades


def test_shipped_table_was_made_by_the_learn_defaults():
    table, manifest = load_values(SHIPPED_VALUES)
    defaults = build_parser().parse_args(["--out", "x"])
    assert manifest["backend"] == DEFAULT_BACKEND == defaults.backend
    assert manifest["fleet"] == DEFAULT_FLEET == defaults.fleet
    assert manifest["policy"] == DEFAULT_POLICY == defaults.policy
    assert manifest["dates"] == LEARNING_DATES == default_dates(defaults.scenario) and defaults.dates is None
    assert manifest["td"]["n"] == defaults.n == 12 and manifest["td"]["gamma"] == defaults.gamma == 0.9
    assert table.days == LEARNING_DATES
    assert table.value.shape == (288, 69) and np.isfinite(table.value).all() and table.value.max() > 0
    assert all(r["rejected"] == 0 for r in manifest["source_runs"])
    assert json.loads((Path(SHIPPED_VALUES) / "manifest.json").read_text())["seed"] == defaults.seed
