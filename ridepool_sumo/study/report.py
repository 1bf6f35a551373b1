"""A study's report: ``report.md`` and ``figures/``, computed from its comparison table only.

Sections appear for the blocks a study has: ``main`` (the paper's table, four-panel figures and
headline comparisons, with the published values of :mod:`paper_values`), ``seeds`` (seed spread),
``tau`` (rebalancing interval), ``twin`` (static vs SUMO) and ``sumo-values`` (value tables
learned on either world). Every number except the paper's comes from the table.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ridepool_sumo.errors import UsageError  # noqa: E402
from ridepool_sumo.sim.simulation import clock_to_seconds  # noqa: E402
from ridepool_sumo.study import paper_values as paper  # noqa: E402
from ridepool_sumo.study.collect import COMMITTED_TABLE, FLEET_FOR_BLOCK, NO_FLEET, TABLE_FILE  # noqa: E402
from ridepool_sumo.study.fleet_for import FleetAnswer  # noqa: E402
from ridepool_sumo.study.grid import Study  # noqa: E402

LABELS = {
    "myopic": "Myopic",
    "nm-beta": "NM-beta",
    "nm-rl": "NM-RL",
    "nm-rl+rejection": "NM-RL R-B",
    "nm-rl+rl": "NM-RL R-RL",
}
MATCHING = ("myopic", "nm-beta", "nm-rl")
REBALANCING = ("nm-rl", "nm-rl+rejection", "nm-rl+rl")
# (column, heading, scale to display units, format)
SHOWN = (
    ("service_rate", "service [%]", 100.0, "{:.2f}"),
    ("mean_wait_s", "wait [min]", 1 / 60, "{:.2f}"),
    ("mean_in_vehicle_s", "in-vehicle [min]", 1 / 60, "{:.2f}"),
    ("vmt_per_passenger_min", "VMT / passenger [veh-min]", 1.0, "{:.2f}"),
    ("relocation_vehicle_minutes", "relocation [veh-min]", 1.0, "{:,.0f}"),
)
PANELS = SHOWN[:4]


def label(variant: str) -> str:
    return LABELS.get(variant, variant)


def in_block(table: pd.DataFrame, *blocks: str) -> pd.DataFrame:
    """Finished runs of any of ``blocks``."""
    ok = table[table["status"] == "ok"]
    return ok[ok["blocks"].str.split(";").apply(lambda b: any(x in b for x in blocks))]


def mean_sd(rows: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Mean, sd and count of every shown KPI per group (sd over the group's runs, ddof 1)."""
    cols = [c for c, *_ in SHOWN]
    g = rows.groupby(by)[cols]
    out = g.mean().add_suffix("_mean").join(g.std(ddof=1).add_suffix("_sd")).join(g.size().rename("n"))
    return out.reset_index()


def change_pct(new: float, base: float) -> float:
    return (new - base) / base * 100.0 if base else float("nan")


def trip_change(new: float, base: float) -> str:
    """``new`` against ``base`` in words: "4.3 % longer (786 s vs 754 s)"."""
    change = change_pct(new, base)
    return f"{abs(change):.1f} % {'longer' if change >= 0 else 'shorter'} ({new:.0f} s vs {base:.0f} s)"


def fmt(value, spec: str = "{:.2f}") -> str:
    return "–" if value is None or (isinstance(value, float) and not np.isfinite(value)) else spec.format(value)


def kpi_cells(row: pd.Series) -> list[str]:
    cells = []
    for col, _, scale, spec in SHOWN:
        m, sd = row[f"{col}_mean"] * scale, row[f"{col}_sd"] * scale
        cells.append(fmt(m, spec) + ("" if not np.isfinite(sd) else " ± " + fmt(sd, spec)))
    return cells


def stats_table(stats: pd.DataFrame, keys: list[str]) -> str:
    rows = [
        [label(r[k]) if k == "variant" else r[k] for k in keys] + kpi_cells(r) + [int(r["n"])]
        for _, r in stats.iterrows()
    ]
    return pd.DataFrame(rows, columns=keys + [h for _, h, *_ in SHOWN] + ["runs"]).to_markdown(
        index=False, disable_numparse=True
    )


def plot_panels(stats: pd.DataFrame, variants: tuple[str, ...], path: Path, title: str) -> Path:
    """The paper's four panels: KPI vs fleet size, a line per policy, error bars = sd over days."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for ax, (col, heading, scale, _) in zip(axes.flat, PANELS):
        for variant in variants:
            s = stats[stats["variant"] == variant].sort_values("fleet")
            if len(s):
                ax.errorbar(
                    s["fleet"],
                    s[f"{col}_mean"] * scale,
                    yerr=s[f"{col}_sd"].fillna(0) * scale,
                    marker="o",
                    capsize=3,
                    label=label(variant),
                )
        ax.set_xlabel("fleet size [vehicles]")
        ax.set_ylabel(heading)
        ax.grid(alpha=0.3)
    axes.flat[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def committed_note(ok: pd.DataFrame) -> str:
    n = int((ok["source"] == COMMITTED_TABLE).sum()) if "source" in ok else 0
    return (
        f" ({n} of the finished from the committed `comparison.csv`: their run folders are not on this machine)"
        if n
        else ""
    )


class Report:
    """Collects markdown sections and figures for one study."""

    def __init__(self, study: Study, table: pd.DataFrame):
        self.study, self.table = study, table
        self.figures = study.folder / "figures"
        self.parts: list[str] = []

    def add(self, *lines: str) -> None:
        self.parts.extend(lines)

    def figure(self, path: Path, caption: str) -> None:
        self.add(f"![{caption}](figures/{path.name})", "")

    def write(self) -> Path:
        self.figures.mkdir(parents=True, exist_ok=True)
        self.header()
        sections = (
            (("main",), self.main),
            (("seeds",), self.seeds),
            (("tau",), self.tau),
            (("twin", "twin-seeds"), self.twin),
            (("sumo-values",), self.sumo_values),
            (("traffic", "traffic-no-fleet"), self.traffic),
        )
        for blocks, section in sections:
            if len(in_block(self.table, *blocks)):
                section(in_block(self.table, *blocks))
        self.failures()
        path = self.study.folder / "report.md"
        tmp = path.with_suffix(".md.tmp")
        tmp.write_text("\n".join(self.parts).rstrip() + "\n", encoding="utf-8")
        tmp.replace(path)
        return path

    # sections -----------------------------------------------------------------------------------
    def header(self) -> None:
        t = self.table
        ok = t[t["status"] == "ok"]
        digests = sorted(ok["code_digest"].dropna().unique())
        self.add(
            f"# Study `{self.study.folder.name}`",
            "",
            self.study.description.strip(),
            "",
            f"Generated by `python -m ridepool_sumo.study report {self.study.folder.as_posix()}` from the run folders "
            f"in `runs/` (table: `comparison.csv`). Runs: {len(ok)} finished, {int((t['status'] == 'failed').sum())} failed, "
            f"{int((t['status'] == 'missing').sum())} missing{committed_note(ok)}; compute {ok['wall_time_s'].sum() / 3600:.2f} h "
            f"(sum of run wall times); code digest{'s' if len(digests) > 1 else ''} {', '.join(f'`{d}`' for d in digests)}.",
            "",
        )
        bad = ok[ok["checks_failed"].fillna("") != ""]
        if len(bad):
            self.add(f"**Book checks failed in {len(bad)} runs:** " + ", ".join(f"`{r}`" for r in bad["run"]), "")
        self.add("Values are mean ± sd over the runs of a row (sd over test days unless said otherwise).", "")

    def main(self, rows: pd.DataFrame) -> None:
        rows = rows[rows["seed"] == rows["seed"].min()]
        stats = mean_sd(rows, ["backend", "variant", "fleet"])
        order = {v: i for i, v in enumerate(MATCHING + REBALANCING[1:])}
        stats = stats.sort_values(
            ["backend", "variant", "fleet"], key=lambda c: c.map(order) if c.name == "variant" else c
        )
        days = sorted(rows["date"].unique())
        self.add(
            "## Main results",
            "",
            f"Test days: {', '.join(days)}; window {rows['start'].iloc[0]}–{rows['end'].iloc[0]}; seed {rows['seed'].min()}.",
            "",
        )
        self.add(stats_table(stats, ["backend", "variant", "fleet"]), "")
        for backend, s in stats.groupby("backend"):
            self.figure(
                plot_panels(
                    s,
                    MATCHING,
                    self.figures / f"matching_{backend}.png",
                    f"Matching policies ({backend} backend), mean ± sd over {len(days)} days",
                ),
                "matching KPIs vs fleet",
            )
            self.figure(
                plot_panels(
                    s,
                    REBALANCING,
                    self.figures / f"rebalancing_{backend}.png",
                    f"Rebalancing with NM-RL matching ({backend}), mean ± sd over {len(days)} days",
                ),
                "rebalancing KPIs vs fleet",
            )
        static = stats[stats["backend"] == stats["backend"].iloc[0]].set_index(["variant", "fleet"])
        self.headline_matching(static)
        self.headline_fleet_for()
        self.headline_rebalancing(static)
        self.rejections_by_hour(rows)

    def headline_matching(self, s: pd.DataFrame) -> None:
        self.add("### NM-RL vs myopic (change in % of myopic; paper's published value beside)", "")
        fleets = sorted({f for v, f in s.index if v == "nm-rl"} & {f for v, f in s.index if v == "myopic"})
        out = []
        for fleet in fleets:
            row = [fleet]
            for col, _heading, *_ in PANELS:
                ours = change_pct(s.loc[("nm-rl", fleet), f"{col}_mean"], s.loc[("myopic", fleet), f"{col}_mean"])
                published = paper.NMRL_VS_MYOPIC[col].get(fleet)
                row += [
                    fmt(ours, "{:+.1f}"),
                    fmt(published, "{:+.1f}"),
                    fmt(None if published is None else ours - published, "{:+.1f}"),
                ]
            out.append(row)
        cols = ["fleet"] + [f"{h.split(' [')[0]} {w}" for _, h, *_ in PANELS for w in ("ours", "paper", "diff")]
        self.add(pd.DataFrame(out, columns=cols).to_markdown(index=False, disable_numparse=True), "")
        pp = [
            f"{f}: {fmt((s.loc[('nm-rl', f), 'service_rate_mean'] - s.loc[('myopic', f), 'service_rate_mean']) * 100, '{:+.2f}')} pp"
            for f in fleets
        ]
        self.add("In percentage points of service: " + ", ".join(pp) + ".", "")

    def headline_fleet_for(self) -> None:
        spec = self.study.fleet_for
        if spec is None:
            return
        rows = in_block(self.table, FLEET_FOR_BLOCK)
        rows = rows[rows["seed"] == rows["seed"].min()] if len(rows) else rows
        ref = rows[(rows["variant"] == spec.reference) & (rows["fleet"] == spec.reference_fleet)]
        self.add(
            f"### Fleet {label(spec.policy)} needs to match {label(spec.reference)} at {spec.reference_fleet:,}", ""
        )
        if len(ref) < len(spec.dates):
            self.add(
                f"Not computed: the {spec.reference} runs at {spec.reference_fleet} on {', '.join(spec.dates)} are not all finished.",
                "",
            )
            return
        answer = FleetAnswer(float(ref["service_rate"].mean()))
        probed = rows[rows["variant"] == spec.policy].groupby("fleet")["service_rate"]
        answer.service = {int(f): float(m) for f, m in probed.mean().items() if probed.size()[f] == len(spec.dates)}
        if not answer.service:
            self.add("Not computed: no bisection runs yet (`python -m ridepool_sumo.study run` does them).", "")
            return
        self.add(
            f"Bisection over fleet size on {', '.join(spec.dates)} (step {spec.step}): {answer.line()}.",
            f"Probed: {', '.join(f'{f}: {v:.2%}' for f, v in sorted(answer.service.items()))}.",
            "",
        )
        if answer.fleet is not None:
            cut = (spec.reference_fleet - answer.fleet) / spec.reference_fleet * 100
            p = paper.FLEET_FOR
            paper_cut = (p["reference_fleet"] - p["fleet"]) / p["reference_fleet"] * 100
            self.add(
                f'Ours: {answer.fleet:,} vehicles, a fleet {cut:.1f} % smaller; paper: {p["fleet"]:,} ({paper_cut:.0f} %, "over 25 %"; '
                f"{p['service_at_fleet']} % vs {p['reference_service']} %). Difference: {cut - paper_cut:+.1f} points of fleet reduction.",
                "",
            )

    def headline_rebalancing(self, s: pd.DataFrame) -> None:
        self.add(
            '### Rebalancing vs NM-RL alone (change in % of NM-RL; paper: largest change over fleets, "up to")', ""
        )
        out = []
        for variant in REBALANCING[1:]:
            fleets = sorted({f for v, f in s.index if v == variant} & {f for v, f in s.index if v == "nm-rl"})
            if not fleets:
                continue
            for col, heading, *_ in PANELS:
                changes = {
                    f: change_pct(s.loc[(variant, f), f"{col}_mean"], s.loc[("nm-rl", f), f"{col}_mean"])
                    for f in fleets
                }
                published = paper.REBALANCING_VS_NMRL[variant][col]
                extreme = max(changes.values()) if published > 0 else min(changes.values())
                per = ", ".join(f"{f}: {fmt(c, '{:+.1f}')}" for f, c in changes.items())
                out.append(
                    [
                        label(variant),
                        heading.split(" [")[0],
                        per,
                        fmt(extreme, "{:+.1f}"),
                        fmt(published, "{:+.1f}"),
                        fmt(extreme - published, "{:+.1f}"),
                    ]
                )
        self.add(
            pd.DataFrame(
                out, columns=["policy", "KPI", "ours by fleet", "ours up to", "paper up to", "diff"]
            ).to_markdown(index=False, disable_numparse=True),
            "",
        )

    def rejections_by_hour(self, rows: pd.DataFrame) -> None:
        fleet = paper.PEAK_REJECTION_CUT["fleet"]
        at = rows[rows["fleet"] == fleet]
        if not len(at):
            return
        fig, ax = plt.subplots(figsize=(9, 4.5))
        curves = {}
        for variant, g in at.groupby("variant"):
            curves[variant] = np.mean([json.loads(x) for x in g["rejections_by_hour"]], axis=0)
            ax.plot(range(24), curves[variant], marker=".", label=label(variant))
        ax.set_xlabel("hour of submission")
        ax.set_ylabel("rejections per hour (mean over days)")
        ax.set_xticks(range(0, 24, 2))
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title(f"Rejections by hour, fleet {fleet:,} ({at['backend'].iloc[0]})")
        fig.tight_layout()
        path = self.figures / f"rejections_by_hour_f{fleet}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self.add(f"### Rejections by hour at {fleet:,} vehicles", "")
        self.figure(path, "rejections by hour")
        if {"myopic", "nm-rl"} <= set(curves):
            peak = int(np.argmax(curves["myopic"]))
            cut = change_pct(curves["nm-rl"][peak], curves["myopic"][peak])
            self.add(
                f"Myopic rejections peak at {peak}:00 ({curves['myopic'][peak]:.0f}/h); NM-RL changes them by {cut:+.1f} % (paper at 18:00: about {paper.PEAK_REJECTION_CUT['change']:+.0f} %).",
                "",
            )

    def seeds(self, rows: pd.DataFrame) -> None:
        date = rows["date"].iloc[0]
        rows = rows[rows["date"] == date]
        stats = mean_sd(rows, ["backend", "variant", "fleet"])
        self.add(
            "## Seed spread",
            "",
            f"{rows['seed'].nunique()} seeds (demand synthesis and initial positions) on {date}; ± is the sd over seeds.",
            "",
        )
        self.add(stats_table(stats, ["backend", "variant", "fleet"]), "")
        pivot = rows.pivot_table(index=["backend", "fleet", "seed"], columns="variant", values="service_rate")
        if {"myopic", "nm-rl"} <= set(pivot.columns):
            gain = (pivot["nm-rl"] - pivot["myopic"]) * 100
            g = gain.groupby(level=["backend", "fleet"]).agg(["mean", "std", "min", "max"]).reset_index()
            self.add(
                "NM-RL − myopic service per seed [pp]:",
                "",
                g.round(2).to_markdown(index=False, disable_numparse=True),
                "",
            )

    def tau(self, rows: pd.DataFrame) -> None:
        stats = mean_sd(rows, ["backend", "variant", "fleet", "rebalance_every_s"])
        self.add("## Rebalancing interval τ (NM-RL R-RL)", "", f"Days: {', '.join(sorted(rows['date'].unique()))}.", "")
        self.add(stats_table(stats, ["variant", "fleet", "rebalance_every_s"]), "")
        fig, axes = plt.subplots(1, 3, figsize=(13, 4))
        for fleet, s in stats.groupby("fleet"):
            s = s.sort_values("rebalance_every_s")
            for ax, (col, heading, scale) in zip(
                axes,
                (
                    ("vmt_per_passenger_min", "VMT per passenger [veh-min]", 1.0),
                    ("mean_wait_s", "mean wait [min]", 1 / 60),
                    ("service_rate", "service rate [%]", 100.0),
                ),
            ):
                ax.plot(s["rebalance_every_s"] / 60, s[f"{col}_mean"] * scale, marker="o", label=f"{fleet:,} vehicles")
                ax.set_xscale("log")
                ax.set_xticks([0.5, 1, 2, 5, 10], ["0.5", "1", "2", "5", "10"])
                ax.set_xlabel("rebalancing interval τ [min]")
                ax.set_ylabel(heading)
                ax.grid(alpha=0.3)
        axes[0].legend()
        fig.suptitle("Rebalancing interval τ of NM-RL R-RL: VMT per passenger against wait and service")
        fig.tight_layout()
        path = self.figures / "tau_tradeoff.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self.figure(path, "tau trade-off")

    def twin(self, rows: pd.DataFrame) -> None:
        seed0 = rows[rows["seed"] == rows["seed"].min()]
        stats = mean_sd(seed0, ["variant", "fleet", "backend"])
        windows = sorted(set(zip(rows["start"], rows["end"])))
        self.add(
            "## The SUMO twin: static vs SUMO",
            "",
            f"Days {', '.join(sorted(rows['date'].unique()))}; window{'s' if len(windows) > 1 else ''} {', '.join(f'{a}–{b}' for a, b in windows)}; seed {rows['seed'].min()} (± over days where there are several).",
            "",
        )
        self.add(stats_table(stats, ["variant", "fleet", "backend"]), "")
        self.figure(self.plot_twin(stats), "static vs SUMO KPIs")
        sumo = rows[rows["backend"] == "sumo"]
        if len(sumo):
            self.add(
                f"Broken promises under SUMO: {int(sumo['late_pickups'].sum()):,} late pickups and {int(sumo['late_dropoffs'].sum()):,} late drop-offs of {int(sumo['served'].sum()):,} served.",
                "",
            )
        gains = {}
        for (backend, fleet), g in rows.groupby(["backend", "fleet"]):
            per = g.pivot_table(index=["date", "seed"], columns="variant", values="service_rate")
            if "myopic" not in per:
                continue
            for variant in [v for v in per.columns if v != "myopic"]:
                d = (per[variant] - per["myopic"]).dropna() * 100
                gains[(fleet, variant, backend)] = (d.mean(), d.std(ddof=1) if len(d) > 1 else float("nan"), len(d))
        out = []
        for fleet, variant in sorted(
            {(f, v) for f, v, _ in gains}, key=lambda k: (k[0], list(LABELS).index(k[1]) if k[1] in LABELS else 99)
        ):
            cells = [fleet, label(variant)]
            for backend in ("static", "sumo"):
                m, sd, n = gains.get((fleet, variant, backend), (float("nan"), float("nan"), 0))
                cells.append(fmt(m, "{:+.2f}") + ("" if not np.isfinite(sd) else f" ± {sd:.2f}") + f" ({n})")
            st, su = (
                gains.get((fleet, variant, "static"), (np.nan,))[0],
                gains.get((fleet, variant, "sumo"), (np.nan,))[0],
            )
            cells.append(fmt(su / st * 100 if np.isfinite(st) and st else None, "{:.0f} %"))
            out.append(cells)
        if out:
            self.add(
                "Service gain over myopic [percentage points] in each world: mean ± sd over paired runs (days, seeds), number of pairs in brackets; the last column is the share of the static gain that SUMO keeps.",
                "",
            )
            self.add(
                pd.DataFrame(out, columns=["fleet", "policy", "static", "SUMO", "SUMO keeps"]).to_markdown(
                    index=False, disable_numparse=True
                ),
                "",
            )

    def plot_twin(self, stats: pd.DataFrame) -> Path:
        """Per fleet (columns) and KPI (rows): a bar pair static | SUMO for each policy."""
        fleets = sorted(stats["fleet"].unique())
        variants = [v for v in LABELS if v in set(stats["variant"])]
        fig, axes = plt.subplots(
            len(PANELS), len(fleets), figsize=(4.5 * len(fleets), 2.6 * len(PANELS)), squeeze=False, sharex=True
        )
        x = np.arange(len(variants))
        for c, fleet in enumerate(fleets):
            for r, (col, heading, scale, _) in enumerate(PANELS):
                ax = axes[r, c]
                for k, backend in enumerate(("static", "sumo")):
                    s = (
                        stats[(stats["fleet"] == fleet) & (stats["backend"] == backend)]
                        .set_index("variant")
                        .reindex(variants)
                    )
                    ax.bar(x + (k - 0.5) * 0.4, s[f"{col}_mean"] * scale, width=0.4, label=backend)
                ax.set_ylabel(heading)
                ax.grid(alpha=0.3, axis="y")
                if r == 0:
                    ax.set_title(f"{fleet:,} vehicles")
            axes[-1, c].set_xticks(x, [label(v) for v in variants], rotation=30, ha="right")
        axes[0, 0].legend()
        fig.suptitle("Static vs SUMO, same window and seed")
        fig.tight_layout()
        path = self.figures / "twin_static_vs_sumo.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    def sumo_values(self, rows: pd.DataFrame) -> None:
        """The block's runs next to the same runs with the shipped (static-learned) table."""
        twin = in_block(self.table, "twin")
        keys = set(zip(rows["backend"], rows["variant"], rows["fleet"], rows["date"], rows["seed"], rows["start"]))
        same = np.array(
            [
                k in keys
                for k in zip(twin["backend"], twin["variant"], twin["fleet"], twin["date"], twin["seed"], twin["start"])
            ],
            dtype=bool,
        )
        shipped = twin[same & (twin["values"] == "shipped").to_numpy()]
        stats = mean_sd(pd.concat([rows, shipped]), ["backend", "variant", "fleet", "values"])
        self.add("## NM-RL on SUMO: values learned on SUMO vs the static-learned table", "")
        self.add(
            "`shipped` is the static-learned 14-day table; the other table's `manifest.json` names its learning runs (backend, days, fleet).",
            "",
        )
        self.add(stats_table(stats, ["backend", "variant", "fleet", "values"]), "")

    def traffic(self, rows: pd.DataFrame) -> None:
        """The fleet on each scenario; its promises; SUMO's realised link times against the data;
        what the fleet does to background traffic; SUMO's wall time."""
        fleet_rows = in_block(rows, "traffic")
        stats = mean_sd(fleet_rows, ["scenario", "variant", "fleet"])
        windows = sorted(set(zip(rows["start"], rows["end"])))
        hours = (clock_to_seconds(windows[0][1]) - clock_to_seconds(windows[0][0])) / 3600.0
        self.add(
            "## The fleet in traffic: scenarios",
            "",
            f"Day {', '.join(sorted(rows['date'].unique()))}; window {', '.join(f'{a}–{b}' for a, b in windows)}; seed {rows['seed'].min()}.",
            "",
        )
        self.add(stats_table(stats, ["scenario", "variant", "fleet"]), "")
        counts = ["served", "late_pickups", "late_dropoffs"]  # float in a table that has missing runs
        promises = (
            fleet_rows[["scenario", "variant", *counts, "plan_end_error_p50_s"]]
            .astype({c: "Int64" for c in counts})
            .assign(variant=fleet_rows["variant"].map(label))
        )
        self.add(
            "Promises under each scenario's traffic (late = after the latest pickup / drop-off the planner promised; plan end: realised − planned end of completed plans, median):",
            "",
        )
        self.add(
            promises.rename(columns={"plan_end_error_p50_s": "plan end error p50 [s]"}).to_markdown(
                index=False, floatfmt=".1f"
            ),
            "",
        )
        self.realised_vs_data(rows[rows["background_trips"].notna()])
        bg = rows[rows["background_trips"].notna()].copy()
        if len(bg):
            cols = {
                "background_trips": "background trips",
                "background_finished": "finished",
                "background_removed": "removed",
                "background_never_entered": "never entered",
                "background_mean_duration_s": "mean trip [s]",
                "background_median_duration_s": "median trip [s]",
                "background_mean_time_loss_s": "mean time loss [s]",
                "teleports": "teleports",
                "gridlock_stopped_short": "stops served short",
                "gridlock_removed": "removed for taxis",
                "gridlock_removed_for_background": "removed for cars",
                "gridlock_rerouted": "taxis rerouted",
                "gridlock_let_in": "let in",
            }
            table = bg.assign(fleet=[f"{label(v)}, {f:,}" for v, f in zip(bg["variant"], bg["fleet"])])[
                ["scenario", "fleet", *cols]
            ]
            for c in (
                "background_trips",
                "background_finished",
                "background_removed",
                "background_never_entered",
                "teleports",
                "gridlock_stopped_short",
                "gridlock_removed",
                "gridlock_removed_for_background",
                "gridlock_rerouted",
                "gridlock_let_in",
            ):
                table[c] = table[c].astype("Int64")
            self.add(
                'Background traffic (trips departing in the window, the finished ones timed; a fleet of 1 taxi is the run without the fleet; removed: taken off the network before their end, for a taxi in a gridlock, after the window for standing 60 s in the drain, or by a SUMO teleport that found no place to land; never entered: trips due in the window still waiting to enter at its end, dropped; teleports: background cars that stood 300 s at a junction and jumped ahead; stops served short: taxis stuck (less than 10 m in 300 s) queued short of a stop on their link that served it where they stood; removed for taxis: background cars taken out of a gridlock that held a taxi so, as their teleport would have; removed for cars: the same for background cars held so, with `jam_relief = "stall"`; taxis rerouted: taxis stuck so before a link full of taxis that took another way; let in: controller steps in which a car held still so that a taxi that had waited 60 s to pull out of its ended stop could):',
                "",
            )
            self.add(
                table.rename(columns=cols).sort_values(["scenario", "fleet"]).to_markdown(index=False, floatfmt=".1f"),
                "",
            )
            for scenario, g in bg.groupby("scenario"):
                alone = g[g["fleet"] == NO_FLEET]
                for _, r in g[g["fleet"] > NO_FLEET].iterrows():
                    if len(alone):
                        said = [
                            f"the {what} background trip {trip_change(r[column], alone[column].mean())}"
                            for what, column in (
                                ("median", "background_median_duration_s"),
                                ("mean", "background_mean_duration_s"),
                            )
                            if pd.notna(r.get(column)) and alone[column].notna().all()
                        ]
                        self.add(
                            f"- {scenario}: {label(r['variant'])} with {r['fleet']:,} taxis makes {' and '.join(said)} than without the fleet."
                        )
            self.add("")
            self.background_by_hour(bg)
            self.background_paired(bg)
            self.background_volumes(bg)
        sumo = rows[rows["backend"] == "sumo"]
        per_hour = pd.DataFrame(
            {
                "scenario": sumo["scenario"],
                "policy": sumo["variant"].map(label),
                "fleet": sumo["fleet"],
                "wall min per window hour": sumo["wall_time_s"] / 60 / hours,
                "SUMO stepping share": sumo["sumo_stepping_s"] / sumo["wall_time_s"],
            }
        )
        self.add(
            "Wall time per window hour (background runs also simulate a 30 min warm-up) and SUMO's share of it (the rest is the controller: matching, state sync, dispatch, planning-time refresh):",
            "",
        )
        self.add(per_hour.sort_values(["scenario", "fleet", "policy"]).to_markdown(index=False, floatfmt=".2f"), "")

    def background_by_hour(self, bg: pd.DataFrame) -> None:
        """Background trips by departure hour, each run against the same scenario's run without the
        fleet: the fleet's effect hour by hour, below and past the hour where the network tips into gridlock."""
        bg = bg[bg["background_by_hour"].apply(lambda x: isinstance(x, str))]
        if bg.empty:
            return
        out = []
        for _, r in bg.iterrows():
            for hour, h in json.loads(r["background_by_hour"]).items():
                out.append(
                    {
                        "scenario": r["scenario"],
                        "fleet": r["fleet"],
                        "run": f"{label(r['variant'])}, {r['fleet']:,}",
                        "hour": hour,
                        "departed": h["trips_departed"],
                        "finished": h["trips_finished"],
                        "removed": h.get("trips_removed"),
                        "median trip [s]": h.get("median_duration_s"),
                        "mean trip [s]": h["mean_duration_s"],
                    }
                )
        hours = pd.DataFrame(out)
        alone = hours[hours["fleet"] == NO_FLEET].set_index(["scenario", "hour"])["mean trip [s]"]
        base = [alone.get((sc, h), np.nan) for sc, h in zip(hours["scenario"], hours["hour"])]
        hours["vs no fleet [%]"] = [
            "" if f == NO_FLEET or b != b else f"{change_pct(v, b):.1f}"
            for f, v, b in zip(hours["fleet"], hours["mean trip [s]"], base)
        ]
        self.add(
            "Background trips by departure hour (finished ones timed; vs no fleet: the mean trip against the same scenario's run with a fleet of 1):",
            "",
        )
        self.add(
            hours.drop(columns="fleet")
            .sort_values(["scenario", "run", "hour"])
            .to_markdown(index=False, floatfmt=".1f"),
            "",
        )
        fig, ax = plt.subplots(figsize=(7, 5))
        for (scenario, run, fleet), g in hours.groupby(["scenario", "run", "fleet"]):
            g = g.sort_values("hour")
            no_fleet = fleet == NO_FLEET
            ax.plot(
                g["hour"].astype(int),
                g["mean trip [s]"] / 60,
                marker="o",
                ls="--" if no_fleet else "-",
                label=f"{scenario}: {'no fleet (1 taxi)' if no_fleet else run}",
            )
        ax.set_xticks(sorted(hours["hour"].astype(int).unique()))
        ax.set_xlabel("departure hour")
        ax.set_ylabel("mean background trip [min]")
        ax.set_title("Background trips by departure hour (dashed: without the fleet)")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)  # below the axes: no line hidden
        fig.tight_layout()
        path = self.figures / "background_by_hour.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self.figure(path, "mean background trip by departure hour")

    def background_paired(self, bg: pd.DataFrame) -> None:
        """Each run's background trips against the same trips without the fleet (``paired_trips``):
        the fleet's own effect, apart from the gridlock tail and the trips taken off the network."""
        if "background_paired" not in bg:
            return
        out = []
        for _, r in bg[bg["background_paired"].apply(lambda x: isinstance(x, str))].iterrows():
            for hour, p in json.loads(r["background_paired"]).items():
                out.append(
                    {
                        "scenario": r["scenario"],
                        "run": f"{label(r['variant'])}, {r['fleet']:,}",
                        "hour": hour,
                        "finished in both": int(p["both"]),
                        "median change [s]": p["median change [s]"],
                        "mean change [s]": p["mean change [s]"],
                        "mean change, both within 1 h [s]": p["mean change, both within 1 h [s]"],
                        "finished without the fleet only": int(p["base only"]),
                        "finished with it only": int(p["run only"]),
                    }
                )
        if not out:
            return
        self.add(
            "The same background trips with and without the fleet, paired trip by trip (the runs share their trips file; by departure hour; change: "
            "the trip's duration with the fleet minus without it, over the trips that finished in both runs; the trips that finished in one run only, "
            "taken off the network or unfinished in the other, are counted, not timed):",
            "",
        )
        self.add(
            pd.DataFrame(out).sort_values(["scenario", "run", "hour"]).to_markdown(index=False, floatfmt=".0f"), ""
        )

    def background_volumes(self, bg: pd.DataFrame) -> None:
        """The background volumes each scenario's runs drove (from their manifests), and beside the
        report a copy of the calibration store they came from, so that another machine can start
        its calibration there (``calibrate --start-from``) and anyone can see how they were found."""
        from ridepool_sumo.scenario import build_scenario
        from ridepool_sumo.traffic.trips import window_hours
        from ridepool_sumo.traffic.volumes import background_dir, calibrated_volumes

        if "background_volumes" not in bg:
            return
        out = []
        for name, g in bg.groupby("scenario"):
            r = g.iloc[0]
            hours = window_hours(clock_to_seconds(r["start"]), clock_to_seconds(r["end"]))
            drove = {
                tuple(np.round(np.multiply(json.loads(v), json.loads(f))[hours], 1))
                for v, f in zip(g["background_volumes"], g["background_factors"])
                if isinstance(v, str) and isinstance(f, str)
            }
            if not drove:
                continue
            scenario = build_scenario(name)
            store = background_dir(scenario)
            try:
                now = calibrated_volumes(scenario, hours)[hours] * np.asarray(scenario.background.hour_factors())[hours]
            except UsageError:
                now = None
            if len(drove) == 1 and now is not None and np.allclose(now, next(iter(drove))):
                copy = self.study.folder / "calibration" / store.name
                copy.mkdir(parents=True, exist_ok=True)
                for f in ("volumes.json", "report.md", "hourly_match.png"):
                    if (store / f).is_file():
                        shutil.copyfile(store / f, copy / f)
                where = f"`calibration/{store.name}/`"
            else:
                where = (
                    "not copied: its runs drove different volumes"
                    if len(drove) > 1
                    else "not copied: no calibration of these hours stored here"
                    if now is None
                    else "not copied: the store holds other volumes now"
                )
            out += [
                {"scenario": name, **{f"{h:02d} h": f"{v:,.0f}" for h, v in zip(hours, volumes)}, "calibration": where}
                for volumes in sorted(drove)
            ]
        if not out:
            return
        self.add(
            "Background trips an hour the runs drove (their manifests: the calibrated volume times the scenario's factor), and the copy of the calibration they came from "
            "(on another machine, `python -m ridepool_sumo.scenario calibrate NAME --start-from FILE` starts rounds at its `volumes.json`, "
            "`--adopt FILE` stores it as it is where its key matches):",
            "",
        )
        table = pd.DataFrame(out)
        self.add(
            table[["scenario", *sorted(c for c in table if c.endswith(" h")), "calibration"]]
            .fillna("")
            .to_markdown(index=False, disable_numparse=True),
            "",
        )

    def realised_vs_data(self, rows: pd.DataFrame) -> None:
        """SUMO's own edgeData of each background run against the data's link times of its hour
        (computed into the table: ``collect.realised_vs_data``)."""
        if "realised_vs_data" not in rows:
            return
        out = []
        for _, r in (
            rows[rows["realised_vs_data"].apply(lambda x: isinstance(x, str))]
            .sort_values(["scenario", "fleet"])
            .iterrows()
        ):
            for hour, q in json.loads(r["realised_vs_data"]).items():
                out.append(
                    [
                        r["scenario"],
                        f"{label(r['variant'])}, {r['fleet']:,}",
                        hour,
                        *(f"{a:.2f} / **{b:.2f}** / {c:.2f}" for a, b, c in (q[:3], q[3:])),
                    ]
                )
        if out:
            self.add(
                "SUMO's realised link times in each background run (its edgeData) over the data's times of the hour, p10 / median / p90: over 1,000 random routes (the calibration target) and over edges weighted by the vehicles that entered them:",
                "",
            )
            self.add(
                pd.DataFrame(out, columns=["scenario", "fleet", "hour", "routes", "edges (flow-weighted)"]).to_markdown(
                    index=False, disable_numparse=True
                ),
                "",
            )

    def failures(self) -> None:
        bad = self.table[self.table["status"] != "ok"]
        if len(bad):
            self.add("## Runs not in this report", "")
            self.add(
                bad[["run", "status"] + (["error"] if "error" in bad else [])]
                .fillna("")
                .to_markdown(index=False, disable_numparse=True),
                "",
            )


def write_report(study: Study, table: pd.DataFrame) -> Path:
    """Write ``comparison.csv``, ``figures/`` and ``report.md`` into the study folder."""
    csv = study.folder / TABLE_FILE
    table.to_csv(csv.with_suffix(".csv.tmp"), index=False)
    csv.with_suffix(".csv.tmp").replace(csv)
    return Report(study, table).write()
