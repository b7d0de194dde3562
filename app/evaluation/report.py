"""The evaluation report: PNG figures, a self-contained index.html and results.json.

The figures are drawn here (matplotlib); the page is the Jinja2 template
`templates/report.html`, which receives them as base64 PNGs and the tables as rows of cells.
"""

from __future__ import annotations

import base64
import io
from pathlib import Path
from typing import Any

import jinja2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import orjson

# The paper's figures (Gupta et al., Sec. 5), degrees.
PAPER_AE = {
    "DEM": (0.6, 2.3),
    "3RD": (0.67, 1.57),
    "Indiv-Prof": (0.27, 0.97),
    "Agg-Prof-Final": (0.10, 0.28),
    "Agg-Prof-Final-GPS": (0.13, 0.41),
}
PAPER_GE = {
    "DEM": (0.54, 1.6),
    "3RD": (0.33, 0.97),
    "Indiv-Prof": (0.22, 0.64),
    "Agg-Prof-Final": (0.09, 0.24),
    "Agg-Prof-Final-GPS": (0.13, 0.35),
}
PAPER_TABLE1 = {  # (density per 500 m, mean AE Indiv-Anch, mean AE Agg-Prof-Final)
    (0.5, 0.1): (11.47, 0.26, 0.16),
    (0.7, 0.15): (13.26, 0.29, 0.13),
    (0.9, 0.2): (16.76, 0.31, 0.14),
    (1.3, 0.3): (18.89, 0.33, 0.16),
    (2.0, 0.5): (20.18, 0.36, 0.17),
}
COLORS = {
    "DEM": "#8c564b",
    "DEM-300m": "#c49c94",
    "3RD": "#9467bd",
    "Indiv-Prof": "#1f77b4",
    "Indiv-Prof-GPS": "#17becf",
    "Agg-Prof-Final": "#d62728",
    "Agg-Prof-Final-GPS": "#ff7f0e",
}


def _png(fig: plt.Figure, out: Path, name: str) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    data = buf.getvalue()
    (out / name).write_bytes(data)
    return base64.b64encode(data).decode()


def _cdf_figure(
    cdfs: dict[str, dict[str, list[float]]],
    paper: dict[str, tuple[float, float]],
    title: str,
    xlabel: str,
    xmax: float,
) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(7.2, 4.4))
    for name, c in cdfs.items():
        if not c["x"]:
            continue
        ax.plot(
            c["x"],
            c["p"],
            label=name,
            color=COLORS.get(name),
            lw=2 if name.startswith("Agg") else 1.4,
        )
        if name in paper:
            p50, p90 = paper[name]
            ax.plot([p50, p90], [0.5, 0.9], "o", mfc="none", color=COLORS.get(name), ms=7)
    ax.plot([], [], "o", mfc="none", color="k", label="paper's 50 % / 90 %")
    ax.set_xlim(0, xmax)
    ax.set_ylim(0, 1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of road (per metre)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return fig


def _cell(v: Any) -> str:
    """A table cell: floats to three decimals, a dash for a missing value."""
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def _template() -> jinja2.Template:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("app.evaluation", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,  # a missing value is an error, not a blank
        keep_trailing_newline=False,
    )
    env.filters["cell"] = _cell
    return env.get_template("report.html")


def write_report(results: dict[str, Any], out: Path) -> Path:
    """Write figures, index.html and results.json into `out`; returns the index path."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_bytes(
        orjson.dumps(results, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY)
    )
    worlds: list[dict[str, Any]] = results["worlds"]
    pooled = results["pooled"]
    first = worlds[0]
    img: dict[str, str] = {}

    # 1. Fig. 12: AE and GE CDFs
    img["fig12a"] = _png(
        _cdf_figure(
            first["cdf_ae"],
            PAPER_AE,
            f"Absolute error of the grade ({first['world']})",
            "absolute error (degrees)",
            3.0,
        ),
        out,
        "fig12a_ae_cdf.png",
    )
    img["fig12b"] = _png(
        _cdf_figure(
            first["cdf_ge"],
            PAPER_GE,
            f"Gradient error over 10 m ({first['world']})",
            "gradient error (degrees per 10 m)",
            1.5,
        ),
        out,
        "fig12b_ge_cdf.png",
    )
    accuracy = []
    for name, s in pooled["methods"].items():
        pa = PAPER_AE.get(name, (None, None))
        pg = PAPER_GE.get(name, (None, None))
        accuracy.append(
            [
                name,
                s.get("ae50_deg"),
                pa[0],
                s.get("ae90_deg"),
                pa[1],
                s.get("ge50_deg"),
                pg[0],
                s.get("ge90_deg"),
                pg[1],
                s.get("coverage"),
            ]
        )

    # 2. Table 1
    rows1 = first["table1"]
    paper1 = [PAPER_TABLE1[(r["acc_thresh_mps2"], r["jerk_thresh_mps3"])] for r in rows1]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    labels = [f"{r['acc_thresh_mps2']}, {r['jerk_thresh_mps3']}" for r in rows1]
    ax[0].bar(labels, [r["density_per_500m"] for r in rows1], color="#1f77b4", label="ours")
    ax[0].plot(labels, [p[0] for p in paper1], "ko", label="paper")
    ax[0].set_ylabel("anchor bins per 500 m")
    ax[0].set_xlabel("acc_thresh (m/s²), jerk_thresh (m/s³)")
    ax[0].legend(fontsize=8)
    ax[0].set_title("Anchor density")
    curves = (
        ("indiv_anch_mean_ae_deg", 1, "o", "Indiv-Anch"),
        ("agg_prof_final_mean_ae_deg", 2, "s", "Agg-Prof-Final"),
    )
    for key, _, marker, name in curves:
        ax[1].plot(labels, [r[key] for r in rows1], f"{marker}-", label=name)
    for _, col, marker, name in curves:
        ax[1].plot(
            labels,
            [p[col] for p in paper1],
            f"{marker}--",
            color="gray",
            mfc="none",
            label=f"paper {name}",
        )
    ax[1].set_ylabel("mean AE (degrees)")
    ax[1].set_xlabel("acc_thresh (m/s²), jerk_thresh (m/s³)")
    ax[1].legend(fontsize=7)
    ax[1].set_title("Accuracy")
    img["table1"] = _png(fig, out, "table1_thresholds.png")
    thresholds = [
        [
            label,
            r["density_per_500m"],
            p[0],
            r["indiv_anch_mean_ae_deg"],
            p[1],
            r["agg_prof_final_mean_ae_deg"],
            p[2],
        ]
        for label, r, p in zip(labels, rows1, paper1, strict=True)
    ]

    # 3. Fig. 15: offset correction
    orr = first["offset_regions"]
    fig, ax = plt.subplots(1, 2, figsize=(10.5, 3.8))
    for key, lab in (
        ("cdf_in_regions", "DEM in high-similarity regions"),
        ("cdf_whole_route", "DEM, whole route"),
    ):
        c = orr[key]
        if c["x"]:
            ax[0].plot(c["x"], c["p"], label=lab)
    ax[0].set_xlim(0, 3)
    ax[0].set_xlabel("absolute error (degrees)")
    ax[0].set_ylabel("fraction")
    ax[0].set_title("DEM accuracy where it is used (Fig. 15a)")
    ax[0].legend(fontsize=8)
    for name, c in first["cdf_offset"].items():
        if c["x"]:
            ax[1].plot(c["x"], c["p"], label=name, ls="--" if "No-Off" in name else "-")
    ax[1].set_xlim(0, 3)
    ax[1].set_xlabel("absolute error (degrees)")
    ax[1].set_title("With and without offset correction (Fig. 15b)")
    ax[1].legend(fontsize=7)
    img["fig15"] = _png(fig, out, "fig15_offset.png")
    offsets = [
        [k, v.get("ae50_deg"), v.get("ae90_deg")] for k, v in pooled["offset_correction"].items()
    ]

    # 4. Fig. 17: aggregation
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    for name, c in first["cdf_aggregation"].items():
        axis = ax[0] if "Anch" in name else ax[1]
        if c["x"]:
            axis.plot(c["x"], c["p"], label=name)
    for a_, t_ in ((ax[0], "Anchors (Fig. 17a)"), (ax[1], "Profiles (Fig. 17b)")):
        a_.set_xlim(0, 1.5)
        a_.set_xlabel("absolute error (degrees)")
        a_.set_title(t_)
        a_.legend(fontsize=7)
    tv = first["trips_vs_accuracy"]
    ax[2].plot([r["n_trips"] for r in tv], [r["ae50_deg"] for r in tv], "o-", label="AE50")
    ax[2].plot([r["n_trips"] for r in tv], [r["ae90_deg"] for r in tv], "s-", label="AE90")
    ax[2].set_xlabel("number of trips aggregated")
    ax[2].set_ylabel("degrees")
    ax[2].set_title("More trips, better grade (Fig. 17c)")
    ax[2].legend(fontsize=8)
    img["fig17"] = _png(fig, out, "fig17_aggregation.png")
    aggregation = [
        [
            k,
            v["anchors"].get("ae50_deg"),
            v["anchors"].get("ae90_deg"),
            v["profile"].get("ae50_deg"),
            v["profile"].get("ae90_deg"),
        ]
        for k, v in pooled["aggregation"].items()
    ]

    # 5. Fig. 11: segment profiles
    profs = first["segment_profiles"]
    if profs:
        fig, axes = plt.subplots(len(profs), 1, figsize=(10, 2.9 * len(profs)), squeeze=False)
        for ax_, p in zip(axes[:, 0], profs, strict=True):
            x = p["x_m"]
            for key, lab, st in (
                ("truth_deg", "truth", "k-"),
                ("dem_deg", "DEM", "-"),
                ("third_deg", "3RD", "-"),
                ("ours_deg", "Agg-Prof-Final", "-"),
            ):
                if p.get(key) is not None:
                    y = [float("nan") if v is None else v for v in p[key]]
                    ax_.plot(
                        x[: len(y)],
                        y,
                        st,
                        label=lab,
                        lw=2 if key in ("truth_deg", "ours_deg") else 1,
                        alpha=0.9 if key != "dem_deg" else 0.6,
                    )
            ax_.set_title(f"{p['label']}: segment {p['segment_id']} ({p['length_m']:.0f} m)")
            ax_.set_ylabel("grade (degrees)")
            ax_.grid(alpha=0.3)
            ax_.legend(fontsize=7, ncol=4)
        axes[-1, 0].set_xlabel("distance along the segment (m)")
        img["fig11"] = _png(fig, out, "fig11_profiles.png")

    # 6. Beyond the paper
    bad = pooled.get("bad_source")
    bad_source = (
        [
            [k, (bad.get(k) or {}).get("ae50_deg"), (bad.get(k) or {}).get("ae90_deg")]
            for k in ("clean_CRH", "CRH", "AVG", "GTM", "CATD")
        ]
        if bad is not None
        else None
    )
    # 7. The level's height sources (issue 9)
    levels = None
    if pooled.get("levels"):
        levels = [
            [
                name,
                (v["Indiv-Prof"] or {}).get("ae50_deg"),
                (v["Indiv-Prof"] or {}).get("ae90_deg"),
                (v["Agg-Prof-Final"] or {}).get("ae50_deg"),
                (v["Agg-Prof-Final"] or {}).get("ae90_deg"),
            ]
            for name, v in pooled["levels"].items()
        ]
        fig, ax = plt.subplots(figsize=(9, 0.45 * len(levels) + 1.2))
        names = [r[0] for r in levels]
        pos = np.arange(len(names))
        ax.barh(pos - 0.2, [r[2] or 0.0 for r in levels], 0.4, label="Indiv-Prof AE90")
        ax.barh(pos + 0.2, [r[4] or 0.0 for r in levels], 0.4, label="Agg-Prof-Final AE90")
        ax.set_yticks(pos, names, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel("AE90 (degrees)")
        ax.set_title("The level from each height source")
        ax.legend(fontsize=8)
        img["levels"] = _png(fig, out, "levels_heights.png")
    trip_only = [
        [k, v.get("ae50_deg"), v.get("ae90_deg"), v.get("ge90_deg"), v.get("evaluated_m")]
        for k, v in (pooled.get("trip_only") or {}).items()
        if v
    ]
    passes_by_situation = [
        [
            method,
            k,
            v.get("ae50_deg"),
            v.get("ae90_deg"),
            v.get("ge90_deg"),
            v.get("evaluated_m"),
        ]
        for method, by in (pooled.get("passes_by_situation") or {}).items()
        for k, v in by.items()
        if v
    ]
    m = pooled["methods"]
    gps = {
        key: {q: m[name].get(q) for q in ("ae50_deg", "ae90_deg")}
        for key, name in (("agg", "Agg-Prof-Final-GPS"), ("indiv", "Indiv-Prof-GPS"))
    }
    per_seed = [
        [
            w["world"],
            w["methods"]["Agg-Prof-Final"]["ae50_deg"],
            w["methods"]["Agg-Prof-Final"]["ae90_deg"],
            w["methods"]["Indiv-Prof"]["ae90_deg"],
            w["methods"]["DEM"]["ae90_deg"],
            w["methods"]["Agg-Prof-Final"]["coverage"],
        ]
        for w in worlds
    ]
    head = results.get("header", {})
    page = _template().render(
        head={
            k: head.get(k, "") for k in ("description", "command", "algorithm_version", "generated")
        },
        img=img,
        per_seed=per_seed,
        accuracy=accuracy,
        first_world=first["world"],
        thresholds=thresholds,
        regions=orr,
        offsets=offsets,
        aggregation=aggregation,
        trips_vs_accuracy=[[r["n_trips"], r["ae50_deg"], r["ae90_deg"], r["draws"]] for r in tv],
        bad_source=bad_source,
        gps=gps,
        levels=levels,
        trip_only=trip_only,
        passes_by_situation=passes_by_situation,
        barometer_trips=sum(w.get("levels", {}).get("barometer_trips", 0) for w in worlds),
        n_trips_total=sum(w.get("levels", {}).get("trips", 0) for w in worlds),
    )
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index
