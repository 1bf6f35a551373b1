"""The traffic sections: KPIs by world, the background by hour, paired trips, the volumes driven, SUMO against the data."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ridepool_sumo.apps.study.collect import NO_FLEET
from ridepool_sumo.apps.study.report_parts import change_pct, label, mean_sd, stats_table, trip_change
from ridepool_sumo.errors import UsageError
from ridepool_sumo.run_config import clock_to_seconds


def kept_by_hour(rows: pd.DataFrame) -> pd.Series:
    """The runs the table keeps by clock hour (:func:`~ridepool_sumo.apps.study.collect.by_hour`)."""
    if "kpis_by_hour" not in rows:
        return pd.Series(False, index=rows.index)
    return rows["kpis_by_hour"].map(lambda x: isinstance(x, dict) and len(x) > 0).astype(bool)


def of_a_day(rows: pd.DataFrame) -> pd.Series:
    """The runs of a whole day."""
    return (rows["start"] == "00:00") & (rows["end"] == "24:00")


POLICY_LINES = {"myopic": "-", "nm-rl": "--"}
"""Line styles of the by-hour figure's policies (any other: dotted)."""


class TrafficSections:
    """Sections of :class:`~ridepool_sumo.apps.study.report.Report` (``self.add``, ``self.figure``, ``self.table``, ``self.study``)."""

    def traffic(self, rows: pd.DataFrame) -> None:
        """The fleet on each scenario; its promises; SUMO's realised link times against the data;
        what the fleet does to background traffic; SUMO's wall time."""
        rows = rows.assign(window=rows["start"] + "–" + rows["end"])  # a study may hold several windows
        fleet_rows = rows[rows["fleet"] != NO_FLEET].sort_values(["window", "world", "variant"], kind="stable")
        stats = mean_sd(fleet_rows, ["window", "world", "variant", "fleet"])
        windows = sorted(set(zip(rows["start"], rows["end"])))
        hours = (clock_to_seconds(windows[0][1]) - clock_to_seconds(windows[0][0])) / 3600.0
        self.add(
            "## The fleet in traffic: scenarios",
            "",
            f"Day {', '.join(sorted(rows['date'].unique()))}; window {', '.join(f'{a}–{b}' for a, b in windows)}; seed {rows['seed'].min()}.",
            "",
        )
        self.add(stats_table(stats, ["window", "world", "variant", "fleet"]), "")
        counts = ["served", "late_pickups", "late_dropoffs"]  # float in a table that has missing runs
        promises = (
            fleet_rows.reindex(  # rows committed before p90 was collected have none
                columns=["window", "world", "variant", *counts, "plan_end_error_p50_s", "plan_end_error_p90_s"]
            )
            .astype({c: "Int64" for c in counts})
            .assign(variant=fleet_rows["variant"].map(label))
        )
        self.add(
            "Promises under each scenario's traffic (late = after the latest pickup / drop-off the planner promised; plan end: realised − planned end of completed plans, median and 90th percentile):",
            "",
        )
        self.add(
            promises.rename(
                columns={"plan_end_error_p50_s": "plan end error p50 [s]", "plan_end_error_p90_s": "p90 [s]"}
            ).to_markdown(index=False, floatfmt=".1f"),
            "",
        )
        self.realised_vs_data(rows[rows["background_trips"].notna()])
        for (start, end), runs in fleet_rows[kept_by_hour(fleet_rows)].groupby(["start", "end"]):
            self.window_by_hour(runs, start, end)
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
                ["world", "fleet", *cols]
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
                "Background traffic (trips departing in the window, the finished ones timed; a fleet of 1 taxi is the run without the fleet; removed: taken off the network before their end, for a taxi in a gridlock, after the window for standing 60 s in the drain, or by a SUMO teleport that found no place to land; never entered: trips due in the window still waiting to enter at its end, dropped; teleports: background cars that stood 300 s at a junction and jumped ahead; stops served short: taxis stuck (less than 10 m in 300 s) queued short of a stop on their link that served it where they stood; removed for taxis: background cars taken out of a gridlock that held a taxi so, as their teleport would have; removed for cars: the same for background cars held so (one jam rule for every vehicle); taxis rerouted: taxis stuck so before a link full of taxis that took another way; let in: controller steps in which a car held still so that a taxi that had waited 60 s to pull out of its ended stop could):",
                "",
            )
            self.add(
                table.rename(columns=cols).sort_values(["world", "fleet"]).to_markdown(index=False, floatfmt=".1f"),
                "",
            )
            for (scenario, start, end, _, _), g in bg.groupby(["world", "start", "end", "date", "seed"]):
                alone = g[g["fleet"] == NO_FLEET]  # the same trips without the fleet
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
                            f"- {scenario}, {start}–{end}: {label(r['variant'])} with {r['fleet']:,} taxis makes {' and '.join(said)} than without the fleet."
                        )
            self.add("")
            self.background_by_hour(bg)
            self.background_paired(bg)
            self.background_volumes(bg)
        sumo = rows[rows["backend"] == "sumo"]
        per_hour = pd.DataFrame(
            {
                "world": sumo["world"],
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
        self.add(per_hour.sort_values(["world", "fleet", "policy"]).to_markdown(index=False, floatfmt=".2f"), "")

    def background_by_hour(self, bg: pd.DataFrame) -> None:
        """Background trips by departure hour, each run against the same scenario's run without the
        fleet: the fleet's effect hour by hour, below and past the hour where the network tips into gridlock."""
        bg = bg[bg["background_by_hour"].apply(lambda x: isinstance(x, dict))]
        if bg.empty:
            return
        out = []
        for _, r in bg.iterrows():
            for hour, h in r["background_by_hour"].items():
                out.append(
                    {
                        "world": r["world"],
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
        alone = hours[hours["fleet"] == NO_FLEET].set_index(["world", "hour"])["mean trip [s]"]
        base = [alone.get((sc, h), np.nan) for sc, h in zip(hours["world"], hours["hour"])]
        hours["vs no fleet [%]"] = [
            "" if f == NO_FLEET or b != b else f"{change_pct(v, b):.1f}"
            for f, v, b in zip(hours["fleet"], hours["mean trip [s]"], base)
        ]
        self.add(
            "Background trips by departure hour (finished ones timed; vs no fleet: the mean trip against the same scenario's run with a fleet of 1):",
            "",
        )
        self.add(
            hours.drop(columns="fleet").sort_values(["world", "run", "hour"]).to_markdown(index=False, floatfmt=".1f"),
            "",
        )
        fig, ax = plt.subplots(figsize=(7, 5))
        for (scenario, run, fleet), g in hours.groupby(["world", "run", "fleet"]):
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
        fig.savefig(path, dpi=110, bbox_inches="tight")  # the legend below the axes is as wide as its labels
        plt.close(fig)
        self.figure(path, "mean background trip by departure hour")

    def background_paired(self, bg: pd.DataFrame) -> None:
        """Each run's background trips against the same trips without the fleet (``paired_trips``):
        the fleet's own effect, apart from the gridlock tail and the trips taken off the network."""
        if "background_paired" not in bg:
            return
        out = []
        for _, r in bg[bg["background_paired"].apply(lambda x: isinstance(x, dict))].iterrows():
            for hour, p in r["background_paired"].items():
                out.append(
                    {
                        "world": r["world"],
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
        self.add(pd.DataFrame(out).sort_values(["world", "run", "hour"]).to_markdown(index=False, floatfmt=".0f"), "")

    def background_volumes(self, bg: pd.DataFrame) -> None:
        """The background volumes each world's runs drove (from their manifests), and whether they
        are the scenario's volumes now (:func:`~ridepool_sumo.traffic.volumes.background_volumes`)."""
        from ridepool_sumo.scenario import build_scenario
        from ridepool_sumo.traffic.trips import window_hours
        from ridepool_sumo.traffic.volumes import background_volumes

        if "background_volumes" not in bg:
            return
        out = []
        for name, g in bg.groupby("world"):
            r = g.iloc[0]
            hours = window_hours(clock_to_seconds(r["start"]), clock_to_seconds(r["end"]))
            drove = {
                tuple(np.round(np.multiply(v, f)[hours], 1))
                for v, f in zip(g["background_volumes"], g["background_factors"])
                if isinstance(v, list) and isinstance(f, list)
            }
            if not drove:
                continue
            try:
                now = background_volumes(build_scenario(r["scenario"]))[hours]
            except UsageError:
                now = None
            base = {tuple(np.round(np.asarray(v)[hours], 1)) for v in g["background_volumes"] if isinstance(v, list)}
            same = now is not None and base == {tuple(np.round(now, 1))}
            out += [
                {
                    "world": name,
                    **{f"{h:02d} h": f"{v:,.0f}" for h, v in zip(hours, volumes)},
                    "the scenario's now": "yes" if same else "no",
                }
                for volumes in sorted(drove)
            ]
        if not out:
            return
        self.add(
            "Background trips an hour the runs drove (their manifests: the scenario's volume times the what-if factors), and whether the scenario gives those base volumes now:",
            "",
        )
        table = pd.DataFrame(out)
        self.add(
            table[["world", *sorted(c for c in table if c.endswith(" h")), "the scenario's now"]]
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
        measured = rows["realised_vs_data"].map(lambda x: isinstance(x, dict)).astype(bool)  # bool also when empty
        for _, r in rows[measured].sort_values(["world", "fleet"]).iterrows():
            for hour, q in r["realised_vs_data"].items():
                out.append(
                    [
                        r["world"],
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
                pd.DataFrame(out, columns=["world", "fleet", "hour", "routes", "edges (flow-weighted)"]).to_markdown(
                    index=False, disable_numparse=True
                ),
                "",
            )
        days = rows[measured & of_a_day(rows)]
        if len(days):
            self.match_by_hour(days)

    def window_by_hour(self, runs: pd.DataFrame, start: str, end: str) -> None:
        """The runs of one window, hour by hour of submission: service and late promises (shares
        of the hour's served), run beside run, and a figure of the three."""
        shown = {"service_rate": "served", "late_pickup_share": "late pickups", "late_dropoff_share": "late drop-offs"}
        runs = runs.sort_values(["world", "variant"])
        names = [f"{r['world']}, {label(r['variant'])}" for _, r in runs.iterrows()]
        hours = sorted({h for k in runs["kpis_by_hour"] for h in k}, key=int)

        def cell(k: dict | None) -> str:
            return " / ".join(f"{100 * k[key]:.1f}" for key in shown) if k else ""

        table = pd.DataFrame(
            {name: [cell(k.get(h)) for h in hours] for name, k in zip(names, runs["kpis_by_hour"])},
            index=pd.Index(hours, name="hour"),
        )
        self.add(
            f"{start}–{end} hour by hour (by the hour the request was submitted): served (% of the hour's requests) / late pickups / late drop-offs (% of its served):",
            "",
        )
        self.add(table.reset_index().to_markdown(index=False, disable_numparse=True), "")
        fig, axes = plt.subplots(1, 3, figsize=(14, 4), sharex=True)
        worlds = list(dict.fromkeys(runs["world"]))  # a colour per world, a line style per policy
        for world, variant, name, k in zip(runs["world"], runs["variant"], names, runs["kpis_by_hour"]):
            mine = sorted(k, key=int)
            style = {"color": plt.cm.tab10(worlds.index(world) % 10), "linestyle": POLICY_LINES.get(variant, ":")}
            for ax, (key, what) in zip(axes, shown.items()):
                ax.plot([int(h) for h in mine], [100 * k[h][key] for h in mine], marker=".", label=name, **style)
                ax.set_title(f"{what} [%]")
        for ax in axes:
            ax.set_xticks([int(h) for h in hours][:: max(1, len(hours) // 8)])
            ax.set_xlabel("hour of submission")
        axes[0].legend(fontsize=7)
        window = f"{start}-{end}".replace(":", "")
        self._save(fig, f"by_hour_{window}.png", f"{start}–{end} hour by hour: service and late promises")

    def _save(self, fig, name: str, caption: str) -> None:
        fig.tight_layout()
        path = self.figures / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self.figure(path, caption)

    def match_by_hour(self, days: pd.DataFrame) -> None:
        """The runs measured over most of a day: realised / data by clock hour, routes and links,
        median with its p10-p90 band, against the goal (routes within 5 %, links within 10 %)."""
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for ax, k, title, tol in ((axes[0], 0, "routes", 0.05), (axes[1], 3, "links, flow-weighted", 0.10)):
            for _, r in days.iterrows():
                hours = sorted(r["realised_vs_data"], key=int)
                q = np.array([r["realised_vs_data"][h][k : k + 3] for h in hours])
                x = [int(h) for h in hours]
                (line,) = ax.plot(x, q[:, 1], marker="o", label=f"{r['world']}: {label(r['variant'])}, {r['fleet']:,}")
                ax.fill_between(x, q[:, 0], q[:, 2], color=line.get_color(), alpha=0.15)
            ax.axhspan(1 - tol, 1 + tol, color="grey", alpha=0.15, lw=0)
            ax.axhline(1.0, color="grey", lw=0.8)
            ax.set_xticks(range(0, 24, 2))
            ax.set_xlabel("clock hour")
            ax.set_title(f"{title}: median, p10-p90 (grey: within {tol:.0%})")
        axes[0].set_ylabel("SUMO realised / data")
        axes[0].legend(fontsize=7)
        self._save(fig, "match_by_hour.png", "SUMO's realised link times over the data's by clock hour")
