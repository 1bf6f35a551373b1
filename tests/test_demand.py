"""Both demand sources: real TLC records and the calibrated February-2024 generator."""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridepool_sumo.data.calibrated import CalibrationInputs, generate_calibrated_day
from ridepool_sumo.data.day import calibration_inputs, hourly_counts
from ridepool_sumo.data.requests import COLUMNS, load_requests, save_requests
from ridepool_sumo.data.tlc import requests_from_tlc
from ridepool_sumo.errors import DataError
from ridepool_sumo.learning.dates import LEARNING_DATES, TEST_DATES
from ridepool_sumo.paths import data_file

SAMPLE = "trips/tlc_yellow_2024H1_sample10k.parquet"
DAY = dt.date(2024, 2, 22)


@pytest.fixture(scope="module")
def calib(manhattan):
    return calibration_inputs(manhattan)


@pytest.fixture(scope="module")
def day(calib):
    return generate_calibrated_day(calib, DAY, seed=0)


def test_tlc_loader_on_real_sample(manhattan):
    path = data_file(manhattan.data_dir, SAMPLE)
    raw = pd.read_parquet(path)
    date = dt.date(2024, 2, 6)
    req, report = requests_from_tlc(path, date, manhattan.zones, seed=1)
    on_date = raw[raw["tpep_pickup_datetime"].dt.date == date]
    manhattan_ids = set(manhattan.zones.location_id.tolist())
    internal = on_date["PULocationID"].isin(manhattan_ids) & on_date["DOLocationID"].isin(manhattan_ids)
    ok_time = on_date["tpep_dropoff_datetime"] >= on_date["tpep_pickup_datetime"]
    assert report.rows_on_date == len(on_date)
    assert report.kept == len(req) == int((internal & ok_time).sum())
    assert report.rows_on_date == report.kept + sum(v for k, v in report.dropped.items() if k != "unparsable_time")
    assert list(req.columns) == list(COLUMNS)
    assert (req["t_submit_s"].diff().dropna() >= 0).all()
    assert req["t_submit_s"].between(0, 86400).all()
    # nodes lie in their zones (or are the stand-in node of a zone without nodes)
    zone_of = manhattan.zones.node_zone
    assert ((zone_of[req["origin_node"]] == req["origin_zone"]) | manhattan.zones.empty_zone[req["origin_zone"]]).all()
    assert ((zone_of[req["dest_node"]] == req["dest_zone"]) | manhattan.zones.empty_zone[req["dest_zone"]]).all()
    assert (req["origin_node"] != req["dest_node"]).all()
    # seeded: same seed same nodes, other seed other nodes
    again, _ = requests_from_tlc(path, date, manhattan.zones, seed=1)
    other, _ = requests_from_tlc(path, date, manhattan.zones, seed=2)
    assert req.equals(again) and not req["origin_node"].equals(other["origin_node"])


def test_tlc_loader_counts_every_drop_reason(manhattan):
    path = data_file(manhattan.data_dir, SAMPLE)
    raw = pd.read_parquet(path).head(40).copy()
    raw["tpep_pickup_datetime"] = pd.Timestamp("2024-02-06 08:00")
    raw["tpep_dropoff_datetime"] = pd.Timestamp("2024-02-06 08:20")
    raw["PULocationID"], raw["DOLocationID"] = 161, 236  # Midtown Center -> Upper East Side North
    raw = raw.astype({"tpep_pickup_datetime": object})
    raw.loc[0, "tpep_pickup_datetime"] = "not a time"
    raw.loc[1, "tpep_dropoff_datetime"] = pd.Timestamp("2024-02-06 07:00")
    raw.loc[2, "PULocationID"] = 264
    raw.loc[3, "DOLocationID"] = 132  # JFK airport
    req, report = requests_from_tlc(path, dt.date(2024, 2, 6), manhattan.zones, trips=raw)
    assert report.dropped == {
        "unparsable_time": 1,
        "dropoff_before_pickup": 1,
        "unknown_zone": 1,
        "outside_manhattan": 1,
    }
    assert report.kept == len(req) == 36


def test_generator_matches_real_marginals(calib, day):
    expected = calib.expected_day_total(DAY)
    derived = pd.read_csv(
        data_file(calib.data_dir, "trips/derived/feb2024_daily_citywide_and_est_manhattan_internal.csv")
    )
    est = float(derived.loc[derived["date"] == DAY.isoformat(), "est_manhattan_internal"].iloc[0])
    assert expected == pytest.approx(est, rel=0.002)  # the independently derived estimate
    assert abs(len(day) - expected) / expected < 0.02
    # hourly profile against real hourly counts x the sample's hourly Manhattan share
    hourly = hourly_counts(day)
    assert np.corrcoef(hourly, calib.expected_hourly(DAY))[0, 1] >= 0.98
    assert int(np.argmax(hourly)) == 18
    # origin-zone shares of the top zones against their real counts x internal share
    lam = calib.expected_zone_hour(DAY).sum(axis=0)
    counts = np.bincount(day["origin_zone"], minlength=69)
    top = np.argsort(lam)[-10:]
    assert np.allclose(counts[top] / len(day), lam[top] / lam.sum(), rtol=0.1)
    # destination shares against the real sample's Manhattan-internal destinations
    sample_dest = calib.od_counts.sum(axis=0) / calib.od_counts.sum()
    dest_share = np.bincount(day["dest_zone"], minlength=69) / len(day)
    assert np.corrcoef(sample_dest, dest_share)[0, 1] > 0.9
    assert day.attrs["provenance"]["synthetic"] is True and "SYNTHETIC" in day.attrs["provenance"]["note"]


def test_twenty_paper_days_average_near_the_paper(calib):
    derived = pd.read_csv(
        data_file(calib.data_dir, "trips/derived/feb2024_daily_citywide_and_est_manhattan_internal.csv")
    )
    days = [dt.date.fromisoformat(d) for d in derived.loc[derived["paper_set"].notna(), "date"]]
    assert [d.isoformat() for d in days] == sorted(LEARNING_DATES + TEST_DATES)  # the paper's 14 + 6 days
    mean = np.mean([calib.expected_day_total(d) for d in days])
    assert mean == pytest.approx(88_039, rel=0.02)  # the paper's requests per day


def test_generator_is_seeded(calib, day):
    assert generate_calibrated_day(calib, DAY, seed=0).equals(day)
    assert not generate_calibrated_day(calib, DAY, seed=1)["t_submit_s"].equals(day["t_submit_s"])


def test_requests_roundtrip_and_validation(tmp_path, manhattan, day):
    path = tmp_path / "day.parquet"
    save_requests(day.head(100), path)
    back = load_requests(path, manhattan.network.n_nodes, 69)
    assert back.equals(day.head(100)) and back.attrs["provenance"]["synthetic"] is True
    bad = day.head(10).copy()
    bad.loc[4, "dest_node"] = 99_999
    bad_path = tmp_path / "bad.csv"
    bad.to_csv(bad_path, index=False)
    with pytest.raises(DataError) as err:
        load_requests(bad_path, manhattan.network.n_nodes, 69)
    assert err.value.column == "dest_node" and err.value.row == 6 and "bad.csv" in str(err.value)


def data_copy_with(tmp_path, manhattan, relpath: str, edit) -> Path:
    """The data directory as symlinks, one file replaced by ``edit(its DataFrame)``."""
    root = tmp_path / "data"
    for f in manhattan.data_dir.rglob("*"):
        if f.is_file():
            (root / f.relative_to(manhattan.data_dir)).parent.mkdir(parents=True, exist_ok=True)
            (root / f.relative_to(manhattan.data_dir)).symlink_to(f)
    target = root / relpath
    df = pd.read_csv(manhattan.data_dir / relpath)
    target.unlink()
    edit(df).to_csv(target, index=False)
    return root


@pytest.mark.parametrize(
    "relpath, edit, attribute, message",
    [
        (
            "trips/yellow_2024-01_04_daily_pickups_citywide.csv",
            lambda d: d.assign(Volume=d["Volume"].where(~d.index.isin([2, 7]), -1)),
            "daily",
            "row 4, column 'Volume': unparsable timestamp or count",
        ),  # the first of two
        (
            "trips/yellow_2024-01_04_daily_pickups_citywide.csv",
            lambda d: d.assign(TimePeriod=d["TimePeriod"].where(d.index != 0, "noon")),
            "daily",
            "row 2, column 'TimePeriod': unparsable timestamp or count",
        ),
        (
            "trips/yellow_2024-01_04_hourly_pickups_citywide.csv",
            lambda d: d.drop(columns="Volume"),
            "hourly",
            "column 'Volume': required column is missing",
        ),
        (
            "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv",
            lambda d: d.drop(columns="pickups"),
            "top_zone_hourly",
            "column 'pickups': required column is missing",
        ),
        (
            "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv",
            lambda d: d.assign(pickups=d["pickups"].where(~d.index.isin([5, 9]), None)),
            "top_zone_hourly",
            "row 7: unparsable timestamp or pickups",
        ),
    ],
)
def test_bad_count_files_name_file_row_and_column(tmp_path, manhattan, relpath, edit, attribute, message):
    root = data_copy_with(tmp_path, manhattan, relpath, edit)
    inputs = CalibrationInputs(root, manhattan.zones, np.zeros((manhattan.zones.n_zones, manhattan.zones.n_zones)))
    with pytest.raises(DataError, match=re.escape(message)) as err:
        getattr(inputs, attribute)
    assert relpath in str(err.value)


def inputs_with(tmp_path, manhattan, relpath: str, edit) -> CalibrationInputs:
    root = data_copy_with(tmp_path, manhattan, relpath, edit)
    return CalibrationInputs(root, manhattan.zones, np.zeros((manhattan.zones.n_zones, manhattan.zones.n_zones)))


def test_a_missing_hourly_count_names_the_file_and_the_first_missing_hour(tmp_path, manhattan):
    relpath = "trips/yellow_2024-01_04_hourly_pickups_citywide.csv"
    gone = ("2024-02-22 05:00:00", "2024-02-22 09:00:00")
    inputs = inputs_with(
        tmp_path, manhattan, relpath, lambda d: d[~d["TimePeriod"].astype(str).str.slice(0, 19).isin(gone)]
    )
    with pytest.raises(DataError, match=re.escape(f"no hourly count for {gone[0]}")) as err:
        inputs.expected_hourly(DAY)
    assert relpath in str(err.value)


def test_a_day_without_zone_hour_counts_names_the_file(tmp_path, manhattan):
    relpath = "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv"
    inputs = inputs_with(
        tmp_path, manhattan, relpath, lambda d: d[~d["timestamp"].astype(str).str.startswith(DAY.isoformat())]
    )
    with pytest.raises(DataError, match=f"no zone-hour counts for {DAY}") as err:
        inputs.expected_zone_hour(DAY)
    assert relpath in str(err.value)


def test_the_covered_days_are_the_generators(calib):
    """The last covered day makes a day; the next one, still in the daily counts, is refused with
    the three files that bound the coverage named."""
    first, last = calib.covered_dates
    assert calib.expected_day_total(last) > 0 and calib.expected_day_total(first) > 0
    after = last + dt.timedelta(days=1)
    assert pd.Timestamp(after) in calib.daily.index
    with pytest.raises(DataError) as err:
        calib.expected_day_total(after)
    text = str(err.value)
    assert f"covers {first}..{last}" in text
    assert all(
        name in text
        for name in (
            "yellow_2024-01_04_daily_pickups_citywide.csv",
            "yellow_2024-01_04_hourly_pickups_citywide.csv",
            "yellow_2024-02_03_top20zones_hourly_pickups.csv",
        )
    )


def test_the_top_zones_never_claim_more_than_95_percent_of_an_hour(tmp_path, manhattan):
    """With the top zones' counts of 18:00 made 50 x larger, they get exactly 95 % of the hour's
    expected demand, the other zones the remaining 5 % (other hours unchanged)."""
    relpath = "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv"
    at = f"{DAY.isoformat()} 18:00"
    inputs = inputs_with(
        tmp_path,
        manhattan,
        relpath,
        lambda d: d.assign(
            pickups=d["pickups"].where(~d["timestamp"].astype(str).str.startswith(at), d["pickups"] * 50)
        ),
    )
    table, lam = inputs.expected_zone_hour(DAY), inputs.expected_hourly(DAY)
    top = inputs.top_zone_hourly
    zones = top[top["timestamp"].dt.date == DAY]["zone"].unique()
    assert table[18, zones].sum() == pytest.approx(0.95 * lam[18], rel=1e-9)
    assert np.delete(table[18], zones).sum() == pytest.approx(0.05 * lam[18], rel=1e-9)
    assert table[3, zones].sum() < 0.95 * lam[3]


def test_weekend_days_are_saturday_and_sunday(calib):
    """Friday 23 and Monday 26 February 2024 are weekdays, the days between the weekend: the day's
    total uses the sample's weekday or weekend Manhattan share."""
    share = {
        d: calib.expected_day_total(dt.date(2024, 2, d)) / float(calib.daily[pd.Timestamp(dt.date(2024, 2, d))])
        for d in (23, 24, 25, 26)
    }
    weekday, weekend = calib.internal_share(weekend=False), calib.internal_share(weekend=True)
    assert weekday != pytest.approx(weekend, rel=1e-6)
    assert [share[d] for d in (23, 24, 25, 26)] == pytest.approx([weekday, weekend, weekend, weekday], rel=1e-12)


def test_zone_tables_against_slow_twins(calib):
    """The zone-hour counts keep every row of a Manhattan zone (index 0 too) and no other; the OD
    counts are the sample's internal trips counted by (origin, destination) pair."""
    top = pd.read_csv(data_file(calib.data_dir, "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv"))
    manhattan_rows = top["PULocationID"].isin(calib.zones.location_id)
    assert len(calib.top_zone_hourly) == manhattan_rows.sum() and (~manhattan_rows).any()
    internal = calib.sample[calib.sample["internal"]]
    slow = np.zeros((calib.zones.n_zones, calib.zones.n_zones))
    for (o, d), n in internal.groupby(["o", "d"]).size().items():
        slow[o, d] = n
    np.testing.assert_array_equal(calib.od_counts, slow)


def test_a_row_of_the_first_zone_is_kept(tmp_path, manhattan, calib):
    """Zone index 0 (LocationID 4) is not among the real top zones: a row of it is added."""
    relpath = "trips/yellow_2024-02_03_top20zones_hourly_pickups.csv"
    first = int(calib.zones.location_id[0])
    inputs = inputs_with(tmp_path, manhattan, relpath, lambda d: pd.concat([d, d.head(1).assign(PULocationID=first)]))
    assert (inputs.top_zone_hourly["zone"] == 0).sum() == 1 and len(inputs.top_zone_hourly) == len(
        calib.top_zone_hourly
    ) + 1


def test_every_zone_is_a_possible_destination(calib):
    """Zones without sample trips keep a floor in the gravity model: P(d | o) > 0 everywhere."""
    assert (calib.od_counts.sum(axis=0) == 0).any() or (calib.od_counts.sum(axis=1) == 0).any()
    assert (calib.destination_probabilities > 0).all()


def test_generated_destinations_follow_p_d_given_o(calib, day):
    """The destination zones drawn for the busiest origin zone follow its row of P(d | o): every
    zone within 4 sigma of its expected count."""
    o = int(day["origin_zone"].value_counts().idxmax())
    drawn = day.loc[day["origin_zone"] == o, "dest_zone"]
    expected = len(drawn) * calib.destination_probabilities[o]
    counts = np.bincount(drawn, minlength=len(expected))
    assert len(drawn) > 2000
    assert (np.abs(counts - expected) <= 4 * np.sqrt(expected) + 1).all()


def test_each_request_is_submitted_in_the_hour_it_was_drawn_for(calib, day):
    """Slow twin of the first draw: the day's Poisson counts per (clock hour, origin zone), drawn
    from the same seeded stream, are exactly the requests submitted in that clock hour from that
    zone; and submissions fill every hour to its edges (uniform over [h, h + 1) h: across the day
    some fall in the first and some in the last second of their hour, ~25 expected in each)."""
    counts = np.random.default_rng([0, DAY.toordinal()]).poisson(calib.expected_zone_hour(DAY))
    t = day["t_submit_s"].to_numpy()
    seen = np.zeros_like(counts)
    np.add.at(seen, ((t // 3600).astype(int), day["origin_zone"].to_numpy()), 1)
    assert np.array_equal(seen, counts)
    second = t % 3600.0
    assert (second < 1.0).sum() > 0 and (second >= 3599.0).sum() > 0


def test_a_generated_day_is_kept_and_read_back_as_made(manhattan, tmp_path, monkeypatch):
    """The calibrated generator's day is cached on disk (its setup costs a second per run); the
    cached table is the generated one, value for value, provenance included, and another seed or
    date is another entry."""
    from ridepool_sumo.data.day import demand_for_day

    monkeypatch.setenv("RIDEPOOL_CACHE", str(tmp_path))
    date = dt.date(2024, 2, 22)
    fresh = generate_calibrated_day(calibration_inputs(manhattan), date, seed=5)
    made = demand_for_day(manhattan, date, seed=5)
    assert len(list((tmp_path / "demand").glob("*.parquet"))) == 1
    again = demand_for_day(manhattan, date, seed=5)
    for table in (made, again):
        pd.testing.assert_frame_equal(table, fresh)
        assert table.attrs == fresh.attrs
    demand_for_day(manhattan, date, seed=6)
    demand_for_day(manhattan, dt.date(2024, 2, 23), seed=5)
    assert len(list((tmp_path / "demand").glob("*.parquet"))) == 3
