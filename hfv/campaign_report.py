"""A campaign's table → Parquet and CSV, summary, ``report.md`` and figures (``hfv campaign``).

The statistics, for each controller, over the flights that flew the whole scenario
(``status = "ok"``; lost flights are counted apart, errors too):

* after-fault altitude error (RMS over the flight after the first fault's onset, m) against the
  fault's severity and against its onset time: median and 5–95 % band (``numpy.percentile``,
  linear interpolation);
* the fraction of flights lost (``status = "lost"``: :func:`hil.plant.loss_of_vehicle`), of
  all the flights that did not raise an error;
* the detection delay: the twin's first change detected at or after the onset, minus the onset
  (s), and the fraction of faults detected;
* paired differences against a baseline controller (dt-mpsp when it flew): flights paired by
  every axis but the controller (the same seed, the same fault, the same start...), the
  difference d = error(other) − error(baseline) of each pair where both flew the whole
  scenario, and a Student t confidence interval on the mean paired difference:
  mean(d) ± t_{1−α/2, n−1} · s_d / √n, s_d the sample standard deviation (ddof 1). Also the
  median of d and the fraction of pairs the baseline wins.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

#: The figure of merit of the plots and of the paired differences.
METRIC = "after_fault_altitude_error_rms_m"
#: The confidence of the paired differences' interval.
CONFIDENCE = 0.95
#: The band of the plots and of the tables: these percentiles (and the median).
BAND = (5.0, 95.0)

_STRING_COLUMNS = {"key", "scenario", "controller", "twin_model", "fault_unit", "fault_type",
                   "status", "lost", "error", "twin_changes"}
_INT_COLUMNS = {"flight", "seed", "before_fault_samples", "after_fault_samples",
                "control_updates", "holds", "mpsp_failures", "twin_changes_count",
                "false_detections"}


# --------------------------------------------------------------------------- statistics


def band(values) -> dict:
    """Median and the :data:`BAND` percentiles of ``values`` (nan when empty), with n."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "median": math.nan, "p5": math.nan, "p95": math.nan}
    lo, mid, hi = np.percentile(v, [BAND[0], 50.0, BAND[1]])
    return {"n": int(v.size), "median": float(mid), "p5": float(lo), "p95": float(hi)}


def t_interval(differences, confidence: float = CONFIDENCE) -> dict:
    """Mean of the paired differences and its Student t confidence interval:
    mean ± t_{(1+c)/2, n−1} · s / √n (s with ddof 1); nan bounds for fewer than 2."""
    from scipy import stats

    d = np.asarray(differences, dtype=float)
    n = int(d.size)
    if n == 0:
        return {"n": 0, "mean": math.nan, "low": math.nan, "high": math.nan}
    mean = float(np.mean(d))
    if n < 2:
        return {"n": n, "mean": mean, "low": math.nan, "high": math.nan}
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1) * np.std(d, ddof=1) / math.sqrt(n))
    return {"n": n, "mean": mean, "low": mean - half, "high": mean + half}


def paired_differences(rows: list[dict], axis_names, baseline: str,
                       metric: str = METRIC) -> dict[str, dict]:
    """For each controller but ``baseline``: the flights paired with the baseline's by every
    axis but the controller, d = metric(other) − metric(baseline) over the pairs where both
    flew the whole scenario; its t interval (:func:`t_interval`), median, the fraction of
    pairs where the baseline's error is lower, and the pairs left out (lost or failed)."""
    match = [a for a in axis_names if a != "controller"]
    by_controller: dict[str, dict] = defaultdict(dict)
    for r in rows:
        by_controller[r["controller"]][tuple(json.dumps(r.get(a)) for a in match)] = r
    base = by_controller.get(baseline, {})
    out = {}
    for name, flights in by_controller.items():
        if name == baseline:
            continue
        d, left_out = [], 0
        for pair_key, r in flights.items():
            b = base.get(pair_key)
            if b is None:
                continue
            if r["status"] != "ok" or b["status"] != "ok":
                left_out += 1
                continue
            d.append(r[metric] - b[metric])
        summary = t_interval(d)
        summary.update({
            "median": float(np.median(d)) if d else math.nan,
            "baseline_better": float(np.mean(np.asarray(d) > 0)) if d else math.nan,
            "left_out": left_out,
        })
        out[name] = summary
    return out


def _controllers(rows):
    return list(dict.fromkeys(r["controller"] for r in rows))


def summarise(rows: list[dict], axis_names) -> dict:
    """The campaign's figures (module doc), as a JSON-able dict."""
    controllers = _controllers(rows)
    per = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        flew = [r for r in mine if r["status"] != "error"]
        ok = [r for r in mine if r["status"] == "ok"]
        faulted = [r for r in ok if r["fault_unit"] is not None]
        delays = [r["detection_delay_s"] for r in faulted]
        per[c] = {
            "flights": len(mine),
            "lost": sum(r["status"] == "lost" for r in mine),
            "errors": sum(r["status"] == "error" for r in mine),
            "fraction_lost": (sum(r["status"] == "lost" for r in flew) / len(flew)
                              if flew else math.nan),
            METRIC: band(r[METRIC] for r in ok),
            "detection_delay_s": band(delays),
            "fraction_detected": (sum(math.isfinite(x) for x in delays) / len(delays)
                                  if delays else math.nan),
            "false_detections": sum(r["false_detections"] or 0 for r in ok),
            "by_severity": _by(rows, c, "fault_severity"),
            "by_onset": _by(rows, c, "fault_time_s"),
        }
    baseline = "dt-mpsp" if "dt-mpsp" in controllers else (controllers[0] if controllers
                                                            else None)
    paired = (paired_differences(rows, axis_names, baseline)
              if baseline is not None and "controller" in axis_names else {})
    return {"metric": METRIC, "band_percentiles": list(BAND), "confidence": CONFIDENCE,
            "flights": len(rows), "controllers": per, "baseline": baseline,
            "paired_differences": paired}


def _by(rows, controller, column) -> list[dict]:
    groups: dict[float, list] = defaultdict(list)
    for r in rows:
        if r["controller"] == controller and r["status"] != "error" and r[column] is not None \
                and math.isfinite(r[column]):
            groups[r[column]].append(r)
    out = []
    for value in sorted(groups):
        g = groups[value]
        ok = [r for r in g if r["status"] == "ok"]
        out.append({"value": value, "flights": len(g),
                    "fraction_lost": sum(r["status"] == "lost" for r in g) / len(g),
                    METRIC: band(r[METRIC] for r in ok),
                    "detection_delay_s": band(r["detection_delay_s"] for r in ok)})
    return out


# --------------------------------------------------------------------------- the table


def write_table(rows: list[dict], out: Path) -> None:
    """``flights.parquet`` and ``flights.csv``: the rows in the campaign's order."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    columns = list(dict.fromkeys(k for r in rows for k in r))
    arrays = []
    for name in columns:
        values = [r.get(name) for r in rows]
        if name in _STRING_COLUMNS:
            arrays.append(pa.array(values, type=pa.string()))
        elif name in _INT_COLUMNS:
            arrays.append(pa.array(values, type=pa.int64()))
        else:
            try:
                arrays.append(pa.array(values))
            except (pa.ArrowInvalid, pa.ArrowTypeError):  # an axis of mixed kinds
                arrays.append(pa.array([None if v is None else str(v) for v in values],
                                       type=pa.string()))
    table = pa.table(arrays, names=columns)
    pq.write_table(table, out / "flights.parquet")
    pa_csv.write_csv(table, out / "flights.csv")


def read_table(path: Path) -> list[dict]:
    """The rows of a ``flights.parquet`` (for a report made again, and for the tests)."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


# --------------------------------------------------------------------------- figures


def write_figures(rows: list[dict], summary: dict, folder: Path) -> list[str]:
    """The after-fault altitude error against severity and onset (median, 5–95 % band, one
    line per controller), the detection delay against severity, the paired differences with
    their intervals, and the fraction lost against severity; the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for key, xlabel, name in (
            ("by_severity", "fault severity (airframe damage: factor on every coefficient)",
             "error_vs_severity.png"),
            ("by_onset", "fault onset time, s", "error_vs_onset.png")):
        fig, ax = plt.subplots(figsize=(7, 4.2))
        drawn = False
        for controller, figures in summary["controllers"].items():
            points = [p for p in figures[key] if p[METRIC]["n"]]
            if not points:
                continue
            x = [p["value"] for p in points]
            mid = [p[METRIC]["median"] for p in points]
            ax.plot(x, mid, "o-", label=controller)
            ax.fill_between(x, [p[METRIC]["p5"] for p in points],
                            [p[METRIC]["p95"] for p in points], alpha=0.2)
            drawn = True
        if drawn:
            ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("after-fault altitude error RMS, m")
            ax.set_title("median and 5–95 % band (flights not lost)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
            fig.tight_layout()
            fig.savefig(folder / name, dpi=110)
            written.append(name)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    drawn = False
    for controller, figures in summary["controllers"].items():
        points = [p for p in figures["by_severity"] if p["detection_delay_s"]["n"]]
        if points:
            x = [p["value"] for p in points]
            ax.plot(x, [p["detection_delay_s"]["median"] for p in points], "o-",
                    label=controller)
            ax.fill_between(x, [p["detection_delay_s"]["p5"] for p in points],
                            [p["detection_delay_s"]["p95"] for p in points], alpha=0.2)
            drawn = True
    if drawn:
        ax.set_xlabel("fault severity")
        ax.set_ylabel("twin detection delay, s")
        ax.set_title("median and 5–95 % band (faults detected, flights not lost)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(folder / "detection_delay_vs_severity.png", dpi=110)
        written.append("detection_delay_vs_severity.png")
    plt.close(fig)
    paired = {c: d for c, d in summary["paired_differences"].items() if d["n"]}
    if paired:
        fig, ax = plt.subplots(figsize=(7, 3.2))
        names = list(paired)
        means = [paired[c]["mean"] for c in names]
        low = [paired[c]["mean"] - paired[c]["low"] for c in names]
        high = [paired[c]["high"] - paired[c]["mean"] for c in names]
        ax.errorbar(means, range(len(names)), xerr=[low, high], fmt="o", capsize=4)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_yticks(range(len(names)), names)
        ax.set_xlabel(f"after-fault altitude RMS, other − {summary['baseline']}, m")
        ax.set_title(f"paired differences: mean and {100 * summary['confidence']:.0f} % "
                     "t interval")
        ax.grid(True, axis="x", alpha=0.3)
        fig.tight_layout()
        fig.savefig(folder / "paired_differences.png", dpi=110)
        written.append("paired_differences.png")
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    drawn = False
    for controller, figures in summary["controllers"].items():
        points = figures["by_severity"]
        if points:
            ax.plot([p["value"] for p in points], [100 * p["fraction_lost"] for p in points],
                    "o-", label=controller)
            drawn = True
    if drawn:
        ax.set_xlabel("fault severity")
        ax.set_ylabel("flights lost, %")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(folder / "lost_vs_severity.png", dpi=110)
        written.append("lost_vs_severity.png")
    plt.close(fig)
    return written


# --------------------------------------------------------------------------- text


def _f(x, digits=3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _band_text(b: dict, unit: str = "") -> str:
    if not b["n"]:
        return "—"
    return f"{_f(b['median'])}{unit} [{_f(b['p5'])}, {_f(b['p95'])}]"


def summary_text(summary: dict, run: dict) -> str:
    """The terminal summary: one line per controller and the paired differences."""
    rate = f" ({run['flights_per_s']:.2f} flights/s)" if run["flights_per_s"] else ""
    mean_load = (f" (mean {run['loadavg_1min_mean']:.1f})"
                 if run.get("loadavg_1min_mean") is not None else "")
    lines = [f"campaign {run['campaign']}: {summary['flights']} flights"
             f"{'' if run['complete'] else ' (incomplete: the rest is not flown yet)'}; "
             f"{run['flown']} flown in {run['wall_time_s']:.1f} s{rate}"
             f", {run['cached']} from the cache; load average {run['loadavg_start'][0]:.1f} → "
             f"{run['loadavg_end'][0]:.1f}{mean_load} on {run['cpu_count']} cores",
             f"{'controller':<14}{'flights':>8}{'lost':>7}{'errors':>7}  "
             f"after-fault altitude RMS m: median [5 %, 95 %]   detection delay s"]
    for c, f in summary["controllers"].items():
        lines.append(f"{c:<14}{f['flights']:>8}{f['lost']:>7}{f['errors']:>7}  "
                     f"{_band_text(f[METRIC]):<44}{_band_text(f['detection_delay_s'])}")
    if summary["paired_differences"]:
        lines.append(f"paired differences vs {summary['baseline']} (other − baseline, m; "
                     f"mean and {100 * summary['confidence']:.0f} % t interval):")
        for c, d in summary["paired_differences"].items():
            lines.append(f"  {c:<14} n={d['n']:<5} mean {_f(d['mean'])} "
                         f"[{_f(d['low'])}, {_f(d['high'])}], median {_f(d['median'])}, "
                         f"{summary['baseline']} better in {_f(100 * d['baseline_better'])} %"
                         f" of pairs ({d['left_out']} left out: lost or failed)")
    return "\n".join(lines)


def report_markdown(campaign, summary: dict, run: dict, figures: list[str]) -> str:
    """``report.md``: what flew, where, how fast, and the figures."""
    mean_load = (f", mean {run['loadavg_1min_mean']:.2f} while flying"
                 if run.get("loadavg_1min_mean") is not None else "")
    out = [f"# Campaign {campaign.name}", ""]
    if campaign.description:
        out += [campaign.description, ""]
    out += [f"Spec `{campaign.source}`; axes: {', '.join(campaign.axis_names) or 'none'}; "
            f"{summary['flights']} flights ({run['flown']} flown in this run in "
            f"{run['wall_time_s']:.1f} s on {run['scheduler']} with {run['workers']} workers, "
            f"{run['cached']} from the cache; load average {run['loadavg_start'][0]:.2f} at "
            f"the start, {run['loadavg_end'][0]:.2f} at the end"
            f"{mean_load}, {run['cpu_count']} cores).",
            "", "Each flight is `hfv sim` of its scenario (the in-process flight, the numbers "
            "of `hfv run`). The error statistics are over the flights that flew the whole "
            "scenario; lost flights are counted apart. Airframe-damage severity is the factor "
            "on every aerodynamic coefficient: 0.4 is the worst, 1.0 no damage.", "",
            "## Per controller", "",
            "| controller | flights | lost | errors | after-fault altitude RMS, m: median "
            "[5 %, 95 %] | detection delay, s | detected | false detections |",
            "|---|---:|---:|---:|---|---|---:|---:|"]
    for c, f in summary["controllers"].items():
        out.append(f"| {c} | {f['flights']} | {f['lost']} ({_f(100 * f['fraction_lost'])} %) "
                   f"| {f['errors']} | {_band_text(f[METRIC])} | "
                   f"{_band_text(f['detection_delay_s'])} | "
                   f"{_f(100 * f['fraction_detected'])} % | {f['false_detections']} |")
    if summary["paired_differences"]:
        out += ["", f"## Paired differences against {summary['baseline']}", "",
                "Pairs: the same values of every axis but the controller (same seed, same "
                "fault). d = error(other) − error(baseline), after-fault altitude RMS, m; "
                f"mean with a {100 * summary['confidence']:.0f} % Student t interval on the "
                "mean paired difference (mean ± t·s/√n). Pairs where either flight was lost or "
                "failed are left out.", "",
                "| controller | pairs | mean d | interval | median d | baseline better | "
                "left out |", "|---|---:|---:|---|---:|---:|---:|"]
        for c, d in summary["paired_differences"].items():
            out.append(f"| {c} | {d['n']} | {_f(d['mean'])} | [{_f(d['low'])}, "
                       f"{_f(d['high'])}] | {_f(d['median'])} | "
                       f"{_f(100 * d['baseline_better'])} % | {d['left_out']} |")
    for key, title in (("by_severity", "severity"), ("by_onset", "onset time, s")):
        out += ["", f"## Against {title}", "",
                f"| controller | {title} | flights | lost | after-fault altitude RMS, m "
                "[5 %, 95 %] | detection delay, s |", "|---|---:|---:|---:|---|---|"]
        for c, f in summary["controllers"].items():
            for p in f[key]:
                out.append(f"| {c} | {p['value']:g} | {p['flights']} | "
                           f"{_f(100 * p['fraction_lost'])} % | {_band_text(p[METRIC])} | "
                           f"{_band_text(p['detection_delay_s'])} |")
    if figures:
        out += ["", "## Figures", ""] + [f"![{name}](figures/{name})" for name in figures]
    return "\n".join(out) + "\n"


def write_outputs(out: Path, campaign, rows: list[dict], run: dict) -> str:
    """Everything of a campaign's folder but the cache; returns the terminal summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(rows, campaign.axis_names)
    if rows:
        write_table(rows, out)
    figures = write_figures(rows, summary, out / "figures") if rows else []
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "campaign.json").write_text(json.dumps(run, indent=1))
    (out / "report.md").write_text(report_markdown(campaign, summary, run, figures))
    return summary_text(summary, run)
