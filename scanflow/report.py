"""The site report: one self-contained HTML page (``results/<site>/report/index.html``).

Everything is inside the one file, for the archive deposit: figures are PNG data URIs made with
matplotlib (Agg, no metadata, fixed style), CSS is inline, no JavaScript, nothing from the network.
The same inputs give the same bytes (no timestamps; every table in a fixed order). A section whose
stage did not run is left out with one line that says so. Ground-truth errors come from the evaluate
stage's own file; the report never reads ``truth/``.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import logging
import math
from pathlib import Path

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from scanflow.errors import ScanflowError
from scanflow.files import read_json

log = logging.getLogger("scanflow.report")

# A fixed look whatever the user's matplotlibrc says (same bytes on every machine with this matplotlib).
STYLE = {
    "font.family": "DejaVu Sans",
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.axisbelow": True,
    "figure.dpi": 100,
    "savefig.dpi": 100,
    "svg.hashsalt": "scanflow",
    "path.simplify": False,
}
DPI = 100
COLOURS = {
    "initial": "#1f77b4",
    "fallback": "#ff7f0e",
    "chain": "#9467bd",
    "failed": "#d62728",
    "coloured": "#2ca02c",
    "hidden": "#d62728",
    "outside": "#bbbbbb",
}
# The pose sources in pipeline order (CONTRACT.md); others follow alphabetically.
SOURCE_ORDER = ("prior", "odometry_wheels", "odometry", "tracking", "fbr", "icp", "global")
LOG_FLOOR = {"trans_err_m": 1e-6, "rot_err_deg": 1e-5}  # exact zeros drawn at the floor of the log axis


# -- inputs -------------------------------------------------------------------------------------------


def read_benchmarks(folder: str | Path) -> dict[str, list[tuple[str, float, float | None]]]:
    """Snakemake's benchmark files below ``folder`` as stage -> [(job, seconds, max_rss_mb)], sorted.

    ``<stage>.tsv`` is one job named after the stage; ``<stage>/<job>.tsv`` (or deeper, e.g.
    ``import/calibration/<id>.tsv``) one job per file. A file with several rows (``repeat()``) gives the
    mean time and the largest memory; ``NA`` (not measured) becomes None."""
    folder = Path(folder)
    out: dict[str, list] = {}
    if not folder.is_dir():
        return out
    for path in sorted(folder.rglob("*.tsv")):
        rel = path.relative_to(folder).with_suffix("")
        stage, job = rel.parts[0], "/".join(rel.parts[1:]) or rel.parts[0]
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f, delimiter="\t"))
        if not rows or "s" not in rows[0]:
            raise ScanflowError(path, "header", "not a Snakemake benchmark file (no column 's')")
        seconds = [_number(r.get("s"), path, "s") for r in rows]
        rss = [_number(r.get("max_rss"), path, "max_rss") for r in rows]
        seconds = [s for s in seconds if s is not None]
        rss = [m for m in rss if m is not None]
        out.setdefault(stage, []).append(
            (job, sum(seconds) / len(seconds) if seconds else 0.0, max(rss) if rss else None)
        )
    return {stage: sorted(jobs) for stage, jobs in sorted(out.items())}


def _number(text, path, column):
    if text is None or text.strip() in ("", "NA", "-"):
        return None
    try:
        return float(text)
    except ValueError:
        raise ScanflowError(path, column, f"expected a number, got {text!r}") from None


def gather_inputs(results: str | Path, config: dict) -> dict:
    """The optional files of ``results/<site>`` that :func:`build_report` shows, loaded; absent ones left
    out (their stage did not run). ``config`` is the validated site config (its scan ids and days)."""
    results = Path(results)

    def optional(rel: str):
        path = results / rel
        return read_json(path) if path.is_file() else None

    scan_ids = [scan["id"] for day in config.get("days", []) for scan in day["scans"]]
    registration = {name: optional(f"registration/{name}.json") for name in ("icp", "graph", "global", "fbr")}
    registration["covariance"] = optional("poses/global_covariance.json")
    extrinsics_dir = results / "camera" / "extrinsics"
    camera = {
        "intrinsics": optional("camera/intrinsics.json"),
        "extrinsics": (
            {p.stem: read_json(p) for p in sorted(extrinsics_dir.glob("*.json"))} if extrinsics_dir.is_dir() else {}
        ),
        "single": optional("camera/extrinsics-single.json"),
    }
    topview = results / "evaluate" / "topview.png"
    change_map, stable = results / "change" / "change_map.png", results / "epoch" / "stable.png"
    fbr_overrides = ((config.get("stages") or {}).get("fbr") or {}).get("pairs") or []
    return dict(
        registration={k: v for k, v in registration.items() if v is not None},
        camera={k: v for k, v in camera.items() if v},
        colour={s: d for s in scan_ids if (d := optional(f"colour/{s}.json")) is not None},
        imports={s: d for s in scan_ids if (d := optional(f"import/{s}.json")) is not None},
        evaluation=optional("evaluate/evaluation.json"),
        evaluation_topview=topview if topview.is_file() else None,
        benchmarks=read_benchmarks(results / "benchmarks"),
        days=config.get("days"),
        fbr_overrides=[sorted(o["pair"]) for o in fbr_overrides if "pair" in o],
        change=optional("change/change.json"),
        epoch=optional("epoch/epoch.json"),
        change_map=change_map if change_map.is_file() else None,
        epoch_stable=stable if stable.is_file() else None,
    )


# -- formatting ---------------------------------------------------------------------------------------


def esc(value) -> str:
    return html.escape(str(value), quote=True)


def fmt(value, digits: int = 2, scale: float = 1.0) -> str:
    """A number for a table: fixed digits after scaling (m -> cm: scale 100); '-' for missing."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int) and scale == 1.0:
        return f"{value:,}"
    return f"{value * scale:.{digits}f}"


def cm(value_m) -> str:
    """Metres shown in centimetres, 2 decimals (the report's unit for residuals)."""
    return fmt(value_m, 2, 100.0)


def pct(value) -> str:
    """A share in percent: one decimal, or three significant digits below 1% (wrong-colour shares)."""
    if value is None:
        return "-"
    return f"{100.0 * value:.1f}%" if value == 0 or abs(value) >= 0.01 else f"{100.0 * value:.3g}%"


def pair_label(pair) -> str:
    return f"{pair[0]}\u2013{pair[1]}"


def table(headers: list[str], rows: list[list], cls: str = "") -> str:
    """An HTML table; cells are escaped unless given as ``("html", text)``."""

    def cell(value, tag):
        text = value[1] if isinstance(value, tuple) and value[0] == "html" else esc(value)
        return f"<{tag}>{text}</{tag}>"

    head = "".join(cell(h, "th") for h in headers)
    body = "\n".join("<tr>" + "".join(cell(v, "td") for v in row) + "</tr>" for row in rows)
    return f'<table class="{esc(cls)}">\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>'


def png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def image(data: bytes, alt: str, cls: str = "figure") -> str:
    return f'<img class="{esc(cls)}" alt="{esc(alt)}" src="{png_uri(data)}">'


def figure_png(fig: Figure) -> bytes:
    """PNG bytes with no metadata that changes (matplotlib's version string left out)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None}, bbox_inches="tight", pad_inches=0.1)
    return buf.getvalue()


def _figure(width: float, height: float, **subplots):
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    return fig, fig.subplots(**subplots)


def _styled(draw):
    """Run a plotting function under the fixed style; return its PNG bytes."""

    def wrapped(*args, **kwargs) -> bytes:
        with matplotlib.style.context("default"), matplotlib.rc_context(STYLE):
            fig = draw(*args, **kwargs)
            return figure_png(fig)

    wrapped.__name__, wrapped.__doc__ = draw.__name__, draw.__doc__
    return wrapped


# -- registration -------------------------------------------------------------------------------------


def registration_rows(registration: dict, metrics_reg: dict, fbr_overrides: list | None = None) -> list[dict]:
    """One row per pair ICP tried (icp.json's order), then the failed pairs only other stages list.

    ``category``: initial (ICP started from its initial source), fallback (from a fallback source),
    chain (retried from the chained poses), failed; ``override``: the pair has per-pair FBR parameters."""
    icp = registration.get("icp") or {}
    initial = icp.get("initial_source")
    residual = {tuple(r["pair"]): r for r in icp.get("overlap_residual", []) if "mean_m" in r}
    residual |= {tuple(r["pair"]): r for r in metrics_reg.get("overlap_residual", [])}
    fbr = {tuple(p["pair"]): p for p in (registration.get("fbr") or {}).get("pairs", [])}
    glob = {tuple(e["pair"]): e for e in (registration.get("global") or {}).get("edges", [])}
    reasons = {(a, b): why for a, b, why in (metrics_reg.get("pairs") or {}).get("failed", [])}
    overrides = {tuple(p) for p in (fbr_overrides or [])}
    rows = []
    records = icp.get("pairs")
    if records is None:  # no icp.json: the pairs the summary kept
        records = [
            {"pair": r["pair"], "kind": "sequential", "status": "registered"}
            for r in metrics_reg.get("overlap_residual", [])
        ]
    for r in records:
        key = tuple(r["pair"])
        start = r.get("start")
        if r.get("status") == "failed":
            category = "failed"
        elif start == "chain":
            category = "chain"
        elif initial is not None and start not in (None, initial):
            category = "fallback"
        else:
            category = "initial"
        res = residual.get(key, {})
        rows.append(
            {
                "pair": list(key),
                "kind": r.get("kind", ""),
                "start": start,
                "status": r.get("status", ""),
                "category": category,
                "override": tuple(sorted(key)) in overrides,
                "overlap": r.get("overlap"),
                "icp_rms_m": r.get("rms_m"),
                "mean_m": res.get("mean_m"),
                "kept_fraction": res.get("kept_fraction"),
                "fbr_inliers": fbr[key].get("inliers") if key in fbr else None,
                "global_rms_m": glob[key].get("rms_m") if key in glob else None,
                "reason": reasons.get(key) or r.get("reason") or "",
            }
        )
    seen = {tuple(r["pair"]) for r in rows}
    for (a, b), why in sorted(reasons.items()):
        if (a, b) not in seen:
            rows.append(
                {
                    "pair": [a, b],
                    "kind": "",
                    "start": None,
                    "status": "failed",
                    "category": "failed",
                    "override": tuple(sorted((a, b))) in overrides,
                    "overlap": None,
                    "icp_rms_m": None,
                    "mean_m": None,
                    "kept_fraction": None,
                    "fbr_inliers": None,
                    "global_rms_m": None,
                    "reason": why,
                }
            )
    return rows


def _category_label(row: dict, initial: str | None) -> str:
    if row["category"] == "failed":
        return "failed"
    if row["category"] == "chain":
        return "retried from the chained poses"
    if row["category"] == "fallback":
        return f"fallback start ({row['start']})"
    return f"start from {initial}" if initial else "registered"


@_styled
def plot_registration(rows: list[dict], initial: str | None = None) -> Figure:
    """Per pair: the ICP overlap residual (mean, cm) as a bar with ICP's own RMS as a dot, and the kept
    fraction; failed pairs in red with their reason, fallback and retried pairs in their own colour,
    FBR-override pairs hatched."""
    n = len(rows)
    fig, (ax_res, ax_kept) = _figure(10.0, 1.2 + 0.28 * n, ncols=2, sharey=True, width_ratios=[3, 1])
    y = list(range(n))
    labels = [pair_label(r["pair"]) + (f" ({r['kind']})" if r["kind"] not in ("", "sequential") else "") for r in rows]
    colours = [COLOURS[r["category"]] for r in rows]
    hatches = ["//" if r["override"] else "" for r in rows]
    mean_cm = [100 * r["mean_m"] if r["mean_m"] is not None else 0.0 for r in rows]
    kept = [r["kept_fraction"] if r["kept_fraction"] is not None else 0.0 for r in rows]
    for yi, m, k, c, h in zip(y, mean_cm, kept, colours, hatches):
        ax_res.barh(yi, m, color=c, hatch=h, edgecolor="black" if h else c, linewidth=0.5, height=0.7)
        ax_kept.barh(yi, k, color=c, hatch=h, edgecolor="black" if h else c, linewidth=0.5, height=0.7)
    dots = [
        (yi, 100 * r["icp_rms_m"]) for yi, r in zip(y, rows) if r["icp_rms_m"] is not None and r["category"] != "failed"
    ]
    if dots:
        ax_res.plot([d[1] for d in dots], [d[0] for d in dots], "o", color="black", markersize=3, label="ICP RMS")
    top = max(mean_cm + [d[1] for d in dots] + [1.0])
    for yi, r in zip(y, rows):
        if r["category"] == "failed":
            # the last stage's reason (the summary joins them "fbr: ...; icp: ..."); all of them in the table
            reason = (r["reason"] or "no reason given").split("; ")[-1]
            reason = reason if len(reason) <= 95 else reason[:92] + "..."
            for ax in (ax_res, ax_kept):
                ax.axhspan(yi - 0.45, yi + 0.45, color=COLOURS["failed"], alpha=0.12, linewidth=0)
            ax_res.text(
                0.01 * top, yi, "failed: " + reason, va="center", ha="left", fontsize=7, color=COLOURS["failed"]
            )
        elif r["mean_m"] is None:
            ax_res.text(
                0.01 * top,
                yi,
                "no overlap residual (computed for sequential pairs)",
                va="center",
                ha="left",
                fontsize=7,
                color="grey",
            )
    ax_res.set_yticks(y, labels, fontsize=7)
    ax_res.set_ylim(n - 0.5, -0.5)
    ax_res.set_xlim(0, 1.15 * top)
    ax_res.set_xlabel("overlap residual, mean (cm)")
    ax_kept.set_xlim(0, 1)
    ax_kept.set_xlabel("kept fraction")
    seen = []
    for r in rows:
        label = _category_label(r, initial)
        if label not in [s[0] for s in seen]:
            seen.append((label, COLOURS[r["category"]]))
    handles = [Patch(facecolor=c, label=label) for label, c in seen]
    if any(r["override"] for r in rows):
        handles.append(Patch(facecolor="white", edgecolor="black", hatch="//", label="per-pair FBR parameters"))
    if dots:
        handles.append(ax_res.lines[0])
    ax_res.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.9)
    ax_res.set_title("Registration residual per pair")
    return fig


def pose_sigmas(covariance: dict) -> dict:
    """scan -> (position sigma in m, rotation sigma in deg): the square roots of the traces of the
    translation and rotation blocks of each 6x6 (rotation first, CONTRACT.md)."""
    out = {}
    for scan, c in covariance.items():
        c = np.asarray(c, dtype=float)
        out[scan] = (float(np.sqrt(max(np.trace(c[3:, 3:]), 0.0))), float(np.degrees(np.sqrt(max(np.trace(c[:3, :3]), 0.0)))))
    return out


@_styled
def plot_pose_sigmas(sigmas: dict) -> Figure:
    """Position and rotation sigma per scan, as bars in campaign order."""
    n = len(sigmas)
    fig, (ax_p, ax_r) = _figure(10.0, 1.2 + 0.22 * n, ncols=2, sharey=True)
    y = list(range(n))
    ax_p.barh(y, [1000 * p for p, _ in sigmas.values()], color=COLOURS["initial"], height=0.7)
    ax_r.barh(y, [r for _, r in sigmas.values()], color=COLOURS["initial"], height=0.7)
    for yi, (p, _) in zip(y, sigmas.values()):
        if p == 0.0:
            ax_p.text(0.0, yi, " reference scan (the datum)", va="center", ha="left", fontsize=7, color="grey")
    ax_p.set_yticks(y, list(sigmas), fontsize=7)
    ax_p.set_ylim(n - 0.5, -0.5)
    ax_p.set_xlabel("position sigma (mm)")
    ax_r.set_xlabel("rotation sigma (deg)")
    ax_p.set_title("Pose uncertainty per scan (1 sigma)")
    return fig


def registration_section(metrics: dict, registration: dict, fbr_overrides: list | None) -> str:
    reg = metrics.get("registration")
    if not reg and not registration.get("icp"):
        return _absent(
            "registration",
            "Registration",
            "The registration stages (fbr, icp, graph, global) did not run for this site.",
        )
    reg = reg or {}
    icp = registration.get("icp") or {}
    initial = icp.get("initial_source")
    rows = registration_rows(registration, reg, fbr_overrides)
    pairs = reg.get("pairs") or {}
    facts = [
        ("pairs registered / tried", f"{pairs.get('registered', '-')} / {pairs.get('total', '-')}"),
        ("failed pairs", str(len(pairs.get("failed", [])))),
        ("ICP started from", initial or "-"),
        (
            "FBR inliers (min / median)",
            f"{fmt((reg.get('fbr_inliers') or {}).get('min'), 0)} / "
            f"{fmt((reg.get('fbr_inliers') or {}).get('median'), 0)}",
        ),
        ("global RMS (cm)", cm(reg.get("global_rms_m"))),
    ]
    if icp.get("unplaced"):
        facts.append(("scans no pair placed", ", ".join(icp["unplaced"])))
    parts = [_facts(facts)]
    if rows:
        parts.append(image(plot_registration(rows, initial), "Registration residual per pair"))
        parts.append(
            table(
                [
                    "pair",
                    "kind",
                    "start",
                    "status",
                    "overlap",
                    "ICP RMS (cm)",
                    "overlap residual mean (cm)",
                    "kept fraction",
                    "FBR inliers",
                    "global RMS (cm)",
                    "reason",
                ],
                [
                    [
                        pair_label(r["pair"]),
                        r["kind"],
                        (r["start"] or "-") + (" (FBR override)" if r["override"] else ""),
                        r["status"],
                        pct(r["overlap"]),
                        cm(r["icp_rms_m"]),
                        cm(r["mean_m"]),
                        fmt(r["kept_fraction"], 3),
                        fmt(r["fbr_inliers"], 0),
                        cm(r["global_rms_m"]),
                        r["reason"],
                    ]
                    for r in rows
                ],
                "numbers",
            )
        )
    attempts = icp.get("attempts") or []
    if attempts:
        parts.append("<h3>ICP attempts that did not enter the graph</h3>")
        parts.append(
            table(
                ["pair", "kind", "start", "status", "overlap", "reason"],
                [
                    [
                        pair_label(a["pair"]),
                        a.get("kind", ""),
                        a.get("start") or "-",
                        a.get("status", ""),
                        pct(a.get("overlap")),
                        a.get("reason") or "",
                    ]
                    for a in attempts
                ],
                "numbers",
            )
        )
    graph = registration.get("graph") or {}
    glob = {tuple(e["pair"]): e for e in (registration.get("global") or {}).get("edges", [])}
    extra = [e for e in graph.get("edges", []) if e.get("source") != "icp"]
    if extra:
        body = table(
            ["pair", "kind", "overlap (ICP poses)", "global RMS before (cm)", "global RMS after (cm)", "status"],
            [
                [
                    pair_label(e["pair"]),
                    e.get("kind", ""),
                    pct(e.get("overlap")),
                    cm(glob.get(tuple(e["pair"]), {}).get("rms_before_m")),
                    cm(glob.get(tuple(e["pair"]), {}).get("rms_m")),
                    glob.get(tuple(e["pair"]), {}).get("status", "-"),
                ]
                for e in extra
            ],
            "numbers",
        )
        parts.append(f"<h3>Other graph edges ({len(extra)}: loop and config pairs, by the ICP poses)</h3>")
        parts.append(_collapsible(body, len(extra), "graph edges"))
    covariance = registration.get("covariance") or {}
    if covariance:
        sigmas = pose_sigmas(covariance)
        sigma_m = (registration.get("global") or {}).get("covariance_sigma_m")
        parts.append("<h3>Pose uncertainty (global registration, 1 sigma, relative to the reference scan)</h3>")
        parts.append(
            "<p>From the optimiser's normal equations at its solution, scaled by the point pairs' residual"
            + (f" ({cm(sigma_m)} cm per axis)" if sigma_m is not None else "")
            + " (poses/global_covariance.json): the uncertainty of the optimiser's own model, which treats "
            "the pairs as independent, not a survey's error bar. It grows with the distance from the "
            "reference scan along the graph.</p>"
        )
        parts.append(image(plot_pose_sigmas(sigmas), "Pose uncertainty per scan"))
        body = table(
            ["scan", "position sigma (mm)", "rotation sigma (deg)"],
            [[s, fmt(1000 * p_, 2), fmt(r_, 4)] for s, (p_, r_) in sigmas.items()],
            "numbers",
        )
        parts.append(_collapsible(body, len(sigmas), "scans"))
    left_out = (registration.get("global") or {}).get("left_out") or []
    if left_out:
        parts.append(f"<p>Left out of the global optimisation: {esc(', '.join(map(str, left_out)))}</p>")
    if metrics.get("tracking"):
        res = metrics["tracking"].get("residual_m") or {}
        parts.append(
            f"<p>Tracking-system calibration residual: median {cm(res.get('median'))} cm, "
            f"max {cm(res.get('max'))} cm.</p>"
        )
    return _section("registration", "Registration", "\n".join(parts))


# -- camera calibration -------------------------------------------------------------------------------


@_styled
def plot_calibration(extrinsics: dict, intrinsics: dict | None = None) -> Figure:
    """Reprojection error (px) per day and capture (mean and max of each capture's own solution; unused
    captures hatched), and the intrinsic calibration's error per board photo."""
    captures = [(day, c) for day, e in extrinsics.items() for c in e.get("captures", [])]
    images = [im for im in (intrinsics or {}).get("images", [])]
    panels = [p for p in ("captures", "images") if (captures if p == "captures" else images)]
    fig, axes = _figure(10.0, 3.2 * len(panels), nrows=len(panels), squeeze=False)
    for ax, panel in zip(axes[:, 0], panels):
        if panel == "captures":
            x = list(range(len(captures)))
            days = list(extrinsics)
            cmap = matplotlib.colormaps["tab10"]
            for xi, (day, c) in zip(x, captures):
                rep = c.get("reprojection_px") or {}
                colour = cmap(days.index(day) % 10)
                hatch = "" if c.get("used", True) else "xx"
                ax.bar(
                    xi - 0.2, rep.get("mean") or 0.0, 0.4, color=colour, hatch=hatch, edgecolor="black", linewidth=0.4
                )
                ax.bar(
                    xi + 0.2,
                    rep.get("max") or 0.0,
                    0.4,
                    color=colour,
                    alpha=0.45,
                    hatch=hatch,
                    edgecolor="black",
                    linewidth=0.4,
                )
                if not rep:
                    ax.text(
                        xi, 0, "not found", rotation=90, ha="center", va="bottom", fontsize=7, color=COLOURS["failed"]
                    )
            ax.set_xticks(x, [c.get("id", "?") for _, c in captures], rotation=60, ha="right", fontsize=7)
            ax.set_ylabel("reprojection error (px)")
            handles = [
                Patch(facecolor=cmap(i % 10), label=f"{d}: mean (solid), max (light)") for i, d in enumerate(days)
            ]
            if any(not c.get("used", True) for _, c in captures):
                handles.append(Patch(facecolor="white", edgecolor="black", hatch="xx", label="capture not used"))
            ax.legend(handles=handles, fontsize=7, loc="upper left")
            ax.set_title("Camera-scanner calibration: reprojection error per day and capture")
        else:
            x = list(range(len(images)))
            err = [im.get("error_px") for im in images]
            ax.bar(
                x,
                [e or 0.0 for e in err],
                color=[COLOURS["initial"] if im.get("found") else COLOURS["failed"] for im in images],
            )
            for xi, e in zip(x, err):
                if e is None:
                    ax.text(
                        xi,
                        0,
                        "board not found",
                        rotation=90,
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color=COLOURS["failed"],
                    )
            if intrinsics.get("rms_px") is not None:
                ax.axhline(
                    intrinsics["rms_px"],
                    color="black",
                    linestyle="--",
                    linewidth=1,
                    label=f"RMS {intrinsics['rms_px']:.3f} px",
                )
                ax.legend(fontsize=7, loc="upper right")
            ax.set_xticks(x, [Path(im.get("file", "?")).name for im in images], rotation=60, ha="right", fontsize=7)
            ax.set_ylabel("reprojection error (px)")
            ax.set_title("Intrinsic calibration: error per board photo")
    return fig


def calibration_section(metrics: dict, camera: dict) -> str:
    cam = metrics.get("camera")
    if not cam and not camera:
        return _absent(
            "calibration",
            "Camera calibration",
            "The camera stages (intrinsics, cocalibrate) did not run for this site.",
        )
    cam = cam or {}
    intr = cam.get("intrinsics") or camera.get("intrinsics") or {}
    given = (camera.get("intrinsics") or {}).get("source") == "given"
    parts = [
        _facts(
            [
                ("model", intr.get("model", "-") + (" (given)" if given else "")),
                ("fx, fy (px)", f"{fmt(intr.get('fx'), 2)}, {fmt(intr.get('fy'), 2)}"),
                ("cx, cy (px)", f"{fmt(intr.get('cx'), 2)}, {fmt(intr.get('cy'), 2)}"),
                ("distortion", ", ".join(fmt(d, 5) for d in intr.get("dist", [])) or "-"),
                (
                    "intrinsic RMS (px)",
                    fmt(cam.get("intrinsics_rms_px", (camera.get("intrinsics") or {}).get("rms_px")), 3),
                ),
            ]
        )
    ]
    extrinsics = camera.get("extrinsics") or {}
    days = cam.get("days") or {
        d: {"reprojection_px": e.get("reprojection_px"), "captures_used": e.get("captures_used")}
        for d, e in extrinsics.items()
    }
    intrinsics = camera.get("intrinsics")
    has_images = bool(intrinsics and intrinsics.get("images"))
    if any(e.get("captures") for e in extrinsics.values()) or has_images:
        parts.append(
            image(plot_calibration(extrinsics, intrinsics), "Calibration reprojection error per day and capture")
        )
    if days:
        rows = []
        for day, d in days.items():
            rep = d.get("reprojection_px") or {}
            method = (extrinsics.get(day) or {}).get("source") or ""
            rows.append(
                [
                    day,
                    fmt(d.get("captures_used"), 0),
                    fmt(rep.get("mean"), 3),
                    fmt(rep.get("max"), 3),
                    "given" if method == "given" else "calibrated",
                ]
            )
        single = camera.get("single")
        if single:
            rep = single.get("reprojection_px") or {}
            rows.append(
                [
                    "one calibration for all days",
                    fmt(single.get("captures_used"), 0),
                    fmt(rep.get("mean"), 3),
                    fmt(rep.get("max"), 3),
                    "comparison",
                ]
            )
        parts.append("<h3>Camera-scanner transform per day (refined over the day's captures)</h3>")
        parts.append(
            table(
                ["day", "captures used", "reprojection mean (px)", "reprojection max (px)", "source"], rows, "numbers"
            )
        )
    captures = [(day, c) for day, e in extrinsics.items() for c in e.get("captures", [])]
    if captures:
        parts.append("<h3>Captures</h3>")
        parts.append(
            table(
                [
                    "day",
                    "capture",
                    "used",
                    "board in photo",
                    "board in scan",
                    "reprojection mean (px)",
                    "reprojection max (px)",
                    "head angle (deg)",
                ],
                [
                    [
                        day,
                        c.get("id", "?"),
                        fmt(bool(c.get("used"))),
                        fmt(bool(c.get("found_in_photo"))),
                        fmt(bool(c.get("found_in_scan"))),
                        fmt((c.get("reprojection_px") or {}).get("mean"), 3),
                        fmt((c.get("reprojection_px") or {}).get("max"), 3),
                        fmt(math.degrees(c["head_angle_rad"]) if c.get("head_angle_rad") is not None else None, 2),
                    ]
                    for day, c in captures
                ],
                "numbers",
            )
        )
    if not days:
        parts.append("<p>No camera-scanner calibration per day (only the intrinsics ran).</p>")
    return _section("calibration", "Camera calibration", "\n".join(parts))


# -- colouring ----------------------------------------------------------------------------------------


def colour_shares(entry: dict) -> tuple[int, int, int]:
    """(coloured, hidden by occlusion, in no photo's view) points of a scan: hidden points are part of
    ``seen_by_no_photo`` (CONTRACT.md's colour keys), the rest of it lies outside every photo."""
    points, coloured, hidden = int(entry["points"]), int(entry["coloured"]), int(entry["hidden"])
    return coloured, hidden, max(points - coloured - hidden, 0)


@_styled
def plot_colour(colour: dict) -> Figure:
    """Stacked bars per scan, as shares of its points: coloured, hidden by occlusion, in no photo's view."""
    scans = list(colour)
    fig, ax = _figure(10.0, 1.2 + 0.3 * len(scans))
    y = list(range(len(scans)))
    left = [0.0] * len(scans)
    for k, (name, label) in enumerate(
        (
            ("coloured", "coloured"),
            ("hidden", "hidden by occlusion"),
            ("outside", "seen by no photo (outside every view)"),
        )
    ):
        share = [colour_shares(colour[s])[k] / max(int(colour[s]["points"]), 1) for s in scans]
        ax.barh(y, share, left=left, color=COLOURS[name], label=label, height=0.7)
        left = [a + b for a, b in zip(left, share)]
    ax.set_yticks(y, scans, fontsize=7)
    ax.set_ylim(len(scans) - 0.5, -0.5)
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of the scan's points")
    ax.legend(fontsize=7, loc="lower right", framealpha=0.9)
    ax.set_title("Colouring per scan")
    return fig


def colour_section(metrics: dict, colour: dict) -> str:
    total = metrics.get("colour")
    if not total and not colour:
        return _absent("colouring", "Colouring", "The colour stage did not run for this site.")
    parts = []
    if total:
        parts.append(
            _facts(
                [
                    ("points", fmt(total.get("points"))),
                    ("coloured", f"{fmt(total.get('coloured'))} ({pct(_ratio(total, 'coloured'))})"),
                    ("hidden by occlusion", f"{fmt(total.get('hidden'))} ({pct(_ratio(total, 'hidden'))})"),
                    (
                        "seen by no photo",
                        f"{fmt(total.get('seen_by_no_photo'))} ({pct(_ratio(total, 'seen_by_no_photo'))})",
                    ),
                    ("stage time (s)", fmt(total.get("stage_seconds"), 1)),
                    ("visibility tests per second", fmt(total.get("tests_per_second"), 0)),
                ]
            )
        )
    if colour:
        parts.append(image(plot_colour(colour), "Colouring per scan"))
        parts.append(
            table(
                [
                    "scan",
                    "points",
                    "photos",
                    "coloured",
                    "hidden by occlusion",
                    "seen by no photo",
                    "coloured share",
                    "time (s)",
                ],
                [
                    [
                        s,
                        fmt(e.get("points")),
                        fmt(e.get("photos")),
                        fmt(e.get("coloured")),
                        fmt(e.get("hidden")),
                        fmt(e.get("seen_by_no_photo")),
                        pct(_ratio(e, "coloured")),
                        fmt(e.get("stage_seconds"), 2),
                    ]
                    for s, e in colour.items()
                ],
                "numbers",
            )
        )
    return _section("colouring", "Colouring", "\n".join(parts))


def _ratio(entry: dict, key: str):
    points = entry.get("points")
    return entry[key] / points if points and entry.get(key) is not None else None


# -- ground truth -------------------------------------------------------------------------------------


def _sources(registration: dict) -> list[str]:
    known = [s for s in SOURCE_ORDER if s in registration]
    return known + sorted(s for s in registration if s not in SOURCE_ORDER)


@_styled
def plot_truth_errors(registration: dict) -> Figure:
    """Pose errors against the ground truth per pose source (median, p90, max), log scale: translation
    (m) and rotation (degrees). Exact zeros sit at the axis floor."""
    sources = _sources(registration)
    fig, axes = _figure(10.0, 1.4 + 0.45 * len(sources), ncols=2, sharey=True)
    y = list(range(len(sources)))
    for ax, key, unit in zip(axes, ("trans_err_m", "rot_err_deg"), ("translation error (m)", "rotation error (deg)")):
        floor = LOG_FLOOR[key]
        for k, (stat, colour) in enumerate((("median", "#1f77b4"), ("p90", "#ff7f0e"), ("max", "#d62728"))):
            values = [max((registration[s].get(key) or {}).get(stat) or 0.0, floor) for s in sources]
            ax.barh(
                [yi + (k - 1) * 0.26 for yi in y],
                [v - floor for v in values],
                left=floor,
                height=0.26,
                color=colour,
                label=stat,
            )
        ax.set_xscale("log")
        ax.set_xlim(left=floor)
        ax.set_xlabel(unit)
    axes[0].set_yticks(y, sources)
    axes[0].set_ylim(len(sources) - 0.5, -0.5)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle("Pose errors against the ground truth, relative to the reference scan")
    return fig


def evaluation_section(evaluation: dict | None, topview: bytes | None) -> str:
    if not evaluation:
        return _absent(
            "evaluation", "Ground-truth errors", "This site has no ground truth (the evaluate stage did not run)."
        )
    parts = []
    reg = evaluation.get("registration") or {}
    if reg:
        parts.append(image(plot_truth_errors(reg), "Pose errors against the ground truth per pose source"))
        rows = []
        for s in _sources(reg):
            e = reg[s]
            t, r = e.get("trans_err_m") or {}, e.get("rot_err_deg") or {}
            rows.append(
                [
                    s,
                    f"{fmt(e.get('scans_placed'))} / {fmt(e.get('scans_total'))}",
                    cm(t.get("median")),
                    cm(t.get("p90")),
                    cm(t.get("max")),
                    fmt(r.get("median"), 3),
                    fmt(r.get("p90"), 3),
                    fmt(r.get("max"), 3),
                ]
            )
        parts.append(
            table(
                [
                    "pose source",
                    "scans placed",
                    "trans. median (cm)",
                    "trans. p90 (cm)",
                    "trans. max (cm)",
                    "rot. median (deg)",
                    "rot. p90 (deg)",
                    "rot. max (deg)",
                ],
                rows,
                "numbers",
            )
        )
    fp = evaluation.get("failed_pairs")
    if fp:
        expected = fp.get("expected")
        found = ", ".join(pair_label(p) for p in fp.get("failed", [])) or "none"
        line = f"Failed pairs: {found}"
        if expected is not None:
            line += f"; expected unregistrable: {', '.join(pair_label(p) for p in expected) or 'none'}"
            line += " (match)" if fp.get("match") else " (MISMATCH)"
        parts.append(f"<p>{esc(line)}.</p>")
    if evaluation.get("tracking_calibration"):
        tc = evaluation["tracking_calibration"]
        parts.append(
            f"<p>Tracking-system calibration X against the truth: {cm(tc.get('trans_err_m'))} cm, "
            f"{fmt(tc.get('rot_err_deg'), 3)} deg.</p>"
        )
    camera = evaluation.get("camera") or {}
    day_rows = [
        [d, cm(v.get("extrinsic_trans_err_m")), fmt(v.get("extrinsic_rot_err_deg"), 3)]
        for d, v in camera.items()
        if d != "single_calibration" and isinstance(v, dict) and "extrinsic_trans_err_m" in v
    ]
    single = camera.get("single_calibration")
    if single:
        day_rows.append(
            [
                "one calibration for all days (mean)",
                cm(single.get("extrinsic_trans_err_m")),
                fmt(single.get("extrinsic_rot_err_deg"), 3),
            ]
        )
    if day_rows:
        parts.append("<h3>Camera-scanner transform against the truth</h3>")
        parts.append(table(["day", "translation error (cm)", "rotation error (deg)"], day_rows, "numbers"))
    intr = camera.get("intrinsics")
    if intr:
        parts.append(
            "<p>Intrinsics minus the truth: "
            + esc(", ".join(f"{k} {fmt(intr[k], 3)} px" for k in ("fx", "fy", "cx", "cy") if k in intr))
            + ".</p>"
        )
    col = evaluation.get("colour")
    if col:
        wrong = col.get("wrong_colour_fraction") or {}
        parts.append("<h3>Colouring against the truth</h3>")
        parts.append(
            table(
                ["", "with the occlusion test", "without it"],
                [
                    [
                        "wrong colour (share of coloured points)",
                        pct(wrong.get("with_test")),
                        pct(wrong.get("without_test")),
                    ],
                    [
                        "wrong points",
                        fmt((col.get("wrong_points") or {}).get("with_test")),
                        fmt((col.get("wrong_points") or {}).get("without_test")),
                    ],
                ],
                "numbers",
            )
            + f"<p>Coverage of the visible points: {pct(col.get('coverage_of_visible'))}.</p>"
        )
    if topview:
        parts.append("<h3>Top view: estimated against true scan positions</h3>")
        parts.append(image(topview, "Top view of the estimated and true scan positions", "wide"))
    return _section("evaluation", "Ground-truth errors", "\n".join(parts))


# -- run time -----------------------------------------------------------------------------------------


def runtime_rows(benchmarks: dict) -> list[list]:
    """[stage, jobs, total s, longest job s, its name, peak RSS MB] per stage, longest total first."""
    rows = []
    for stage, jobs in benchmarks.items():
        seconds = [j[1] for j in jobs]
        rss = [j[2] for j in jobs if j[2] is not None]
        longest = max(jobs, key=lambda j: (j[1], j[0]))
        rows.append([stage, len(jobs), sum(seconds), longest[1], longest[0], max(rss) if rss else None])
    return sorted(rows, key=lambda r: (-r[2], r[0]))


@_styled
def plot_runtime(benchmarks: dict) -> Figure:
    """Horizontal bars per stage: the sum of its jobs' wall-clock times and its longest job."""
    rows = runtime_rows(benchmarks)
    fig, ax = _figure(10.0, 1.2 + 0.35 * len(rows))
    y = list(range(len(rows)))
    ax.barh([yi - 0.18 for yi in y], [r[2] for r in rows], height=0.36, color="#1f77b4", label="sum over jobs")
    ax.barh([yi + 0.18 for yi in y], [r[3] for r in rows], height=0.36, color="#ff7f0e", label="longest job")
    ax.set_yticks(y, [f"{r[0]} ({r[1]} job{'s' if r[1] != 1 else ''})" for r in rows], fontsize=8)
    ax.set_ylim(len(rows) - 0.5, -0.5)
    ax.set_xlabel("wall-clock time (s)")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("Run time per stage (Snakemake benchmarks)")
    return fig


def runtime_section(benchmarks: dict) -> str:
    if not benchmarks:
        return _absent("runtime", "Run time", "No benchmark files: the workflow recorded no run times for this site.")
    rows = runtime_rows(benchmarks)
    total = sum(r[2] for r in rows)
    body = [
        f"<p>Sum of all benchmarked jobs: {fmt(total, 1)} s (jobs may have run in parallel).</p>",
        image(plot_runtime(benchmarks), "Run time per stage"),
        table(
            ["stage", "jobs", "total (s)", "longest job (s)", "longest job", "peak RSS (MB)"],
            [[r[0], r[1], fmt(r[2], 2), fmt(r[3], 2), r[4], fmt(r[5], 1)] for r in rows],
            "numbers",
        ),
    ]
    return _section("runtime", "Run time", "\n".join(body))


# -- header and page ----------------------------------------------------------------------------------


def header(site: dict, days: list | None, imports: dict) -> str:
    facts = [
        (label, site.get(key))
        for key, label in (
            ("monument", "monument"),
            ("location", "location"),
            ("crs", "coordinate reference system"),
            ("operator", "operator"),
            ("organisation", "organisation"),
            ("licence", "licence of the raw data"),
            ("description", "description"),
        )
    ]
    facts = [
        (k, v if v not in (None, "") else ("local frame" if k.startswith("coordinate") else None)) for k, v in facts
    ]
    parts = [
        f"<h1>{esc(site.get('name') or site.get('id', 'site'))}</h1>",
        f'<p class="sub">scanflow site report: <code>{esc(site.get("id", ""))}</code></p>',
        _facts([(k, v) for k, v in facts if v]),
    ]
    instruments = site.get("instruments") or {}
    if instruments:
        parts.append("<h3>Instruments</h3>")
        parts.append(
            table(
                ["role", "make", "model", "serial"],
                [
                    [role.replace("_", " "), i.get("make") or "-", i.get("model") or "-", i.get("serial") or "-"]
                    for role, i in instruments.items()
                ],
            )
        )
    if days:
        rows = []
        for d in days:
            ids = [s["id"] for s in d.get("scans", [])]
            date = d.get("date") or _acquired_date(ids, imports) or "-"
            rows.append([d["id"], date, len(ids), ", ".join(ids), d.get("conditions") or ""])
        parts.append("<h3>Days</h3>")
        parts.append(table(["day", "date", "scans", "scan ids", "conditions"], rows))
    return "<header>\n" + "\n".join(parts) + "\n</header>"


def _acquired_date(scan_ids: list[str], imports: dict) -> str | None:
    stamps = sorted(
        str(t)[:10] for s in scan_ids if (t := ((imports.get(s) or {}).get("driver_meta") or {}).get("acquired"))
    )
    return stamps[0] if stamps else None


def scans_section(metrics: dict, imports: dict) -> str:
    imp = metrics.get("import")
    if not imp and not imports:
        return _absent("scans", "Scans", "The import stage did not run for this site.")
    imp = imp or {}
    parts = [_facts([(k.replace("_", " "), fmt(v)) for k, v in imp.items()])]
    if imports:
        parts.append(
            _collapsible(
                table(
                    ["scan", "day", "points", "format", "scanner", "acquired", "range median (m)"],
                    [
                        [
                            s,
                            e.get("day", "-"),
                            fmt(e.get("points")),
                            (e.get("source") or {}).get("driver", "-"),
                            " ".join(
                                filter(
                                    None, ((e.get("sensor") or {}).get("make"), (e.get("sensor") or {}).get("model"))
                                )
                            )
                            or "-",
                            ((e.get("driver_meta") or {}).get("acquired") or "-"),
                            fmt((e.get("range_m") or {}).get("median"), 2),
                        ]
                        for s, e in imports.items()
                    ],
                    "numbers",
                ),
                len(imports),
                "scans",
            )
        )
    if metrics.get("export"):
        ex = metrics["export"]
        parts.append(
            f"<p>Exported: {fmt(ex.get('scans'))} scans, {fmt(ex.get('points'))} points, "
            f"{fmt(ex.get('images'))} images.</p>"
        )
    return _section("scans", "Scans", "\n".join(parts))


def floorplan_section(floorplan_png: bytes | None) -> str:
    if not floorplan_png:
        return _absent("floorplan", "Floor plan", "No floor plan: the floorplan stage did not run for this site.")
    return _section("floorplan", "Floor plan", image(floorplan_png, "Floor plan of the site", "wide"))


def _section(ident: str, title: str, body: str) -> str:
    return f'<section id="{esc(ident)}">\n<h2>{esc(title)}</h2>\n{body}\n</section>'


def _absent(ident: str, title: str, line: str) -> str:
    return f'<section id="{esc(ident)}" class="absent">\n<h2>{esc(title)}</h2>\n<p>{esc(line)}</p>\n</section>'


def _facts(items: list[tuple[str, str]]) -> str:
    rows = "\n".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in items)
    return f'<table class="facts">\n{rows}\n</table>'


def _collapsible(body: str, n: int, what: str, limit: int = 25) -> str:
    """Long tables fold away (HTML's own <details>, no script); short ones show in full."""
    if n <= limit:
        return body
    return f"<details><summary>{n} {esc(what)} (click to show)</summary>\n{body}\n</details>"


CSS = """
body { font-family: "DejaVu Sans", Verdana, Arial, sans-serif; font-size: 14px; color: #222; max-width: 1100px;
       margin: 0 auto; padding: 1em 1.5em; line-height: 1.4; background: #fff; }
h1 { font-size: 1.8em; margin-bottom: 0.1em; }
h2 { border-bottom: 2px solid #1f77b4; padding-bottom: 0.2em; margin-top: 2em; }
h3 { margin-top: 1.4em; font-size: 1.1em; }
p.sub { color: #666; margin-top: 0; }
nav { margin: 1em 0; padding: 0.5em; background: #f3f6fa; }
nav a { margin-right: 1em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
thead th { background: #eef2f7; }
table.facts th { background: #f7f7f7; font-weight: normal; color: #555; white-space: nowrap; }
table.numbers td { font-variant-numeric: tabular-nums; }
img.figure, img.wide { display: block; max-width: 100%; height: auto; margin: 0.8em 0; border: 1px solid #eee; }
section.absent p { color: #777; font-style: italic; }
footer { margin-top: 3em; color: #777; font-size: 0.85em; border-top: 1px solid #ccc; padding-top: 0.5em; }
""".strip()


def build_report(
    *,
    site: dict,
    metrics: dict,
    floorplan_png: str | Path | None = None,
    registration: dict | None = None,
    camera: dict | None = None,
    colour: dict | None = None,
    evaluation: dict | None = None,
    evaluation_topview: str | Path | None = None,
    benchmarks: dict | None = None,
    days: list | None = None,
    imports: dict | None = None,
    fbr_overrides: list | None = None,
    change: dict | None = None,
    epoch: dict | None = None,
    change_map: str | Path | None = None,
    epoch_stable: str | Path | None = None,
) -> str:
    """The page as a string. ``site``: the config's site section; ``days``: the config's days (dates,
    scan ids); ``registration``: loaded icp/graph/global/fbr JSONs (any may be missing); ``camera``:
    {intrinsics, extrinsics: {day: json}, single}; ``colour`` / ``imports``: scan -> its JSON;
    ``benchmarks``: :func:`read_benchmarks`; ``fbr_overrides``: the pairs with per-pair FBR parameters."""
    registration, camera, colour, imports = registration or {}, camera or {}, colour or {}, imports or {}
    floor = _read_png(floorplan_png)
    topview = _read_png(evaluation_topview)
    sections = [
        scans_section(metrics, imports),
        floorplan_section(floor),
        registration_section(metrics, registration, fbr_overrides),
        calibration_section(metrics, camera),
        colour_section(metrics, colour),
        evaluation_section(evaluation if evaluation is not None else metrics.get("evaluation"), topview),
    ]
    if change or epoch:  # only a later campaign has the section (others would only say they have none)
        from scanflow.report_change import change_section

        sections.append(change_section(change, epoch, _read_png(change_map), _read_png(epoch_stable),
                                       evaluation if evaluation is not None else metrics.get("evaluation")))  # fmt: skip
    sections.append(runtime_section(benchmarks or {}))
    titles = [
        ("scans", "Scans"),
        ("floorplan", "Floor plan"),
        ("registration", "Registration"),
        ("calibration", "Camera calibration"),
        ("colouring", "Colouring"),
        ("evaluation", "Ground-truth errors"),
    ] + ([("change", "Change")] if change or epoch else []) + [
        ("runtime", "Run time"),
    ]
    nav = "<nav>" + " ".join(f'<a href="#{i}">{esc(t)}</a>' for i, t in titles) + "</nav>"
    title = f"scanflow report: {site.get('name') or site.get('id', '')}"
    from scanflow import __version__

    footer = (
        f"<footer>Written by scanflow {esc(__version__)} from the files of results/{esc(site.get('id', ''))}/ "
        f"(metrics.json and each stage's own JSON); figures made with matplotlib {esc(matplotlib.__version__)}. "
        "Lengths in metres or centimetres as labelled, angles in degrees, reprojection errors in pixels. "
        "The page is self-contained: no script, no network.</footer>"
    )
    page = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>\n{CSS}\n</style>",
        "</head>",
        "<body>",
        header(site, days, imports),
        nav,
        *sections,
        footer,
        "</body>",
        "</html>",
    ]
    return "\n".join(page) + "\n"


def _read_png(path) -> bytes | None:
    if path is None:
        return None
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScanflowError(path, None, "file not found") from None
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ScanflowError(path, "signature", "not a PNG file")
    return data
