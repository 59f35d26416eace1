"""``report.html`` of a `video2sim run` folder: one self-contained page (images, video and
plots inlined as data URIs / SVG, opens from disk with no network).

Sections (element ids, which the tests look for):
``#summary`` verdict, input, stage timings · ``#inputs`` input thumbnails ·
``#segmentation`` every (sub-sampled) frame with the part labels tinted and each joint's
axis drawn as an arrow (rotation red, translation green, as in the paper's figures) ·
``#parts`` per-part table: type, axis, range, pitch, replay IoU, and metrics against
ground truth where the capture has it · ``#losses`` loss curves of the optimisation ·
``#replay`` the side-by-side replay video of the sim check · ``#files`` links to the asset
files (relative, so they open beside the report).
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np
from PIL import Image

REPORT_VERSION = 1
RED = (220, 30, 30)  # rotation axes
GREEN = (20, 170, 60)  # translation axes
MAX_FRAMES = 24  # frames shown in the segmentation strip


def _jpeg_uri(img: np.ndarray, quality: int = 85) -> str:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def _read_json(path: Path) -> dict | list | None:
    """The JSON file ``path``, or None if a stage did not write it."""
    from video2sim.errors import read_json

    return read_json(path, "rerun `video2sim run` with --force") if path.exists() else None


# --------------------------------------------------------------------------- axis arrows


def part_points(cap, depth0: np.ndarray, labels0: np.ndarray, part_id: int) -> np.ndarray | None:
    """[K, 3] world points of the part's valid pixels of frame 0's depth [H, W] and labels
    [H, W] (None if fewer than 5)."""
    from video2sim.geometry import backproject

    m = (labels0 == part_id) & (depth0 > 0)
    if m.sum() < 5:
        return None
    return backproject(depth0, cap.K_of(0), cap.c2w_cv[0])[m]


def axis_arrows(part: dict, points: np.ndarray, t: int) -> list[tuple[np.ndarray, np.ndarray, tuple]]:
    """World-frame arrows (start [3], end [3], colour) for one part at frame ``t`` given its
    frame-0 points [K, 3]: the rotation axis (red), the stretch of the axis line that the
    part spans (2-98 % of its points projected on it, 10 % margin); the translation
    direction (green) from the part's median point moved to frame t, as long as the
    observed travel (at least 10 cm)."""
    d = np.asarray(part["axis_direction"], float)
    d = d / np.linalg.norm(d)
    anchor = np.median(points, axis=0)
    arrows = []
    kind = part["motion_type"]
    if kind in ("R", "RT") and part.get("axis_point") is not None:
        q = np.asarray(part["axis_point"], float)
        s = (points - q) @ d
        lo, hi = np.percentile(s, [2, 98])
        pad = 0.1 * max(hi - lo, 0.05)
        arrows.append((q + (lo - pad) * d, q + (hi + pad) * d, RED))
    if kind in ("T", "RT"):
        a = np.asarray(part.get("translation") or [0.0] * (t + 1), float)
        travel = max(float(np.ptp(a)), 0.1)
        sign = 1.0 if a[np.argmax(np.abs(a))] >= 0 else -1.0
        start = anchor + float(a[t]) * d
        arrows.append((start, start + sign * travel * d, GREEN))
    return arrows


def draw_arrows(img: np.ndarray, arrows, K: np.ndarray, c2w_cv: np.ndarray, thickness: int = 2) -> np.ndarray:
    """Project each world arrow with the frame's camera and draw it (clipped: arrows
    behind the camera are skipped)."""
    import cv2

    from video2sim.geometry import project

    out = np.ascontiguousarray(img.copy())
    for a, b, colour in arrows:
        uv, z = project(np.stack([a, b]), K, c2w_cv)
        if np.any(z <= 1e-3) or not np.all(np.isfinite(uv)):
            continue
        if np.abs(uv).max() > 1e5:
            continue
        p0, p1 = (tuple(int(round(c)) for c in uv[0]), tuple(int(round(c)) for c in uv[1]))
        tip = min(0.3, 10.0 / max(float(np.linalg.norm(uv[1] - uv[0])), 1.0))  # a ~10 px head
        cv2.arrowedLine(out, p0, p1, (0, 0, 0), thickness + 2, cv2.LINE_AA, tipLength=tip)  # dark outline
        cv2.arrowedLine(out, p0, p1, colour, thickness, cv2.LINE_AA, tipLength=tip)
    return out


# --------------------------------------------------------------------------- plots


def loss_svg(history: list[dict], width: int = 720, height: int = 260) -> str:
    """Inline SVG of the loss terms against iteration (log y axis)."""
    keys = [k for k in ("total", "rend", "normal", "motion") if any(k in r for r in history)]
    colours = {"total": "#222", "rend": "#1f77b4", "normal": "#ff7f0e", "motion": "#2ca02c"}
    its = np.array([r.get("iter", i) for i, r in enumerate(history)], float)
    series = {}
    for k in keys:
        v = np.array([float(r.get(k, np.nan)) for r in history])
        ok = np.isfinite(v) & (v > 0)
        if ok.sum() >= 2:
            series[k] = (its[ok], np.log10(v[ok]))
    if not series:
        return '<p id="loss-curve">no loss history (an init-only analysis)</p>'
    x0, x1 = its.min(), max(its.max(), its.min() + 1)
    ylo = min(s[1].min() for s in series.values())
    yhi = max(max(s[1].max() for s in series.values()), ylo + 1e-3)
    pad, right = 40, 110  # the legend sits in the right margin

    def xy(x, y):
        return (pad + (x - x0) / (x1 - x0) * (width - pad - right), height - pad - (y - ylo) / (yhi - ylo) * (height - 2 * pad))

    parts = [f'<svg id="loss-curve" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'style="background:#fff;border:1px solid #ccc">',
             f'<line x1="{pad}" y1="{height - pad}" x2="{width - right}" y2="{height - pad}" stroke="#888"/>',
             f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{height - pad}" stroke="#888"/>',
             f'<text x="{(width - right) / 2}" y="{height - 8}" font-size="12" text-anchor="middle">iteration '
             f'({x0:.0f} .. {its.max():.0f})</text>',
             f'<text x="4" y="{pad - 10}" font-size="12">log10 loss ({ylo:.2f} .. {yhi:.2f})</text>']
    for n, (k, (x, y)) in enumerate(series.items()):
        pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in (xy(xx, yy) for xx, yy in zip(x, y)))
        parts.append(f'<polyline class="loss" data-term="{k}" points="{pts}" fill="none" stroke="{colours[k]}" '
                     'stroke-width="1.5"/>')
        parts.append(f'<text x="{width - right + 10}" y="{pad + 16 * n}" font-size="13" fill="{colours[k]}">{k}</text>')
    parts.append("</svg>")
    return "".join(parts)


# --------------------------------------------------------------------------- tables


def _fmt_vec(v) -> str:
    return "—" if v is None else "[" + ", ".join(f"{x:+.3f}" for x in v) + "]"


def _range_text(p: dict) -> str:
    out = []
    if p["motion_type"] in ("R", "RT") and p.get("rotation"):
        r = np.degrees(np.asarray(p["rotation"], float))
        out.append(f"{r.min():.1f}° .. {r.max():.1f}°")
    if p["motion_type"] in ("T", "RT") and p.get("translation"):
        a = 100 * np.asarray(p["translation"], float)
        out.append(f"{a.min():.1f} .. {a.max():.1f} cm")
    return ", ".join(out) or "—"


def part_rows(analysis: dict, sim_check: dict | None, gt_eval: dict | None) -> list[dict]:
    links = (sim_check or {}).get("replay", {}).get("links", {})
    iou_by_part = {int(s["part_id"]): s.get("iou_mean") for s in links.values()
                   if s.get("role") == "part" and s.get("part_id") is not None}
    gt_by_pred = {}
    for r in (gt_eval or {}).get("parts", []):
        if r.get("pred_id") is not None:
            gt_by_pred[int(r["pred_id"])] = r
    rows = []
    for p in analysis.get("parts", []):
        pid = int(p["id"])
        g = gt_by_pred.get(pid)
        rows.append({"id": pid, "type": p["motion_type"], "axis": _fmt_vec(p["axis_direction"]),
                     "point": _fmt_vec(p.get("axis_point")), "range": _range_text(p),
                     "pitch": "—" if p.get("pitch") is None else f"{100 * p['pitch']:.2f} cm/rad",
                     "replay_iou": iou_by_part.get(pid),
                     "gt": None if g is None else {"name": g["name"], "type": g["gt_type"], "iou": g["iou_video"],
                                                   "type_ok": g["type_ok"], "ae": g["ae_deg"], "pe": g["pe_cm"]}})
    return rows


def _cell(x, fmt="{:.3f}") -> str:
    return "—" if x is None else (x if isinstance(x, str) else fmt.format(x))


def parts_table(rows: list[dict], has_gt: bool) -> str:
    head = ["part", "type", "axis direction", "axis point (m)", "range", "pitch", "replay IoU"]
    if has_gt:
        head += ["GT part", "GT type", "IoU vs GT", "AE (°)", "PE (cm)"]
    out = ['<table id="parts-table"><tr>' + "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for r in rows:
        cells = [str(r["id"]), r["type"], r["axis"], r["point"], r["range"], r["pitch"], _cell(r["replay_iou"])]
        if has_gt:
            g = r["gt"]
            cells += (["(no match)"] + ["—"] * 4 if g is None else
                      [g["name"], g["type"] + ("" if g["type_ok"] else " ✗"), _cell(g["iou"]), _cell(g["ae"], "{:.2f}"),
                       _cell(g["pe"], "{:.2f}")])
        out.append('<tr class="part-row">' + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    out.append("</table>")
    return "".join(out)


# --------------------------------------------------------------------------- page


def segmentation_strip(cap, analysis_dir: Path, analysis: dict) -> str:
    from video2sim.capture import read_label_map
    from video2sim.preview import overlay

    seg = analysis_dir / "segmentation"
    labels0 = read_label_map(seg / "00000.png")
    depth0 = cap.depth(0)
    anchors = {int(p["id"]): part_points(cap, depth0, labels0, int(p["id"])) for p in analysis.get("parts", [])}
    idx = np.unique(np.linspace(0, cap.num_frames - 1, min(MAX_FRAMES, cap.num_frames)).round().astype(int))
    cells = []
    for t in idx:
        img = overlay(cap.image(t), read_label_map(seg / f"{t:05d}.png"))
        arrows = [a for p in analysis.get("parts", []) if anchors[int(p["id"])] is not None
                  for a in axis_arrows(p, anchors[int(p["id"])], int(t))]
        img = draw_arrows(img, arrows, cap.K_of(int(t)), cap.c2w_cv[int(t)])
        cells.append(f'<figure class="frame"><img src="{_jpeg_uri(img)}" alt="frame {t}"><figcaption>frame {t}'
                     "</figcaption></figure>")
    return "".join(cells)


def _video_html(asset: Path, sim_check: dict | None) -> str:
    if not sim_check or not sim_check.get("video"):
        return "<p>no replay video (the check wrote none)</p>"
    vp = Path(sim_check["video"])
    vp = vp if vp.is_absolute() else asset / vp
    if not vp.exists():
        vp = asset / vp.name
    if not vp.exists():
        return f"<p>replay video {html.escape(vp.name)} is missing</p>"
    data = base64.b64encode(vp.read_bytes()).decode()
    rel = f"asset/{vp.name}"
    if vp.suffix == ".gif":
        return f'<img id="replay-video" src="data:image/gif;base64,{data}" alt="replay"><p><a href="{rel}">{rel}</a></p>'
    poster = ""
    try:
        import imageio.v2 as iio

        frames = iio.mimread(vp, memtest=False)
        poster = f' poster="{_jpeg_uri(np.asarray(frames[len(frames) // 2])[..., :3])}"'
    except (OSError, RuntimeError, ValueError, IndexError):
        poster = ""
    return (f'<video id="replay-video" controls loop muted{poster} src="data:video/mp4;base64,{data}"></video>'
            f'<p>left: the video, right: the asset replayed in MuJoCo from the same camera. '
            f'File: <a href="{rel}">{rel}</a></p>')


CSS = """body{font-family:DejaVu Sans,Arial,sans-serif;margin:20px;color:#222;max-width:1400px}
h1{font-size:22px}h2{font-size:18px;border-bottom:1px solid #ddd;padding-bottom:4px;margin-top:28px}
.pass{color:#0a7d2c;font-weight:bold}.fail{color:#b00020;font-weight:bold}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:4px 8px;text-align:left}
th{background:#f3f3f3}.frames{display:flex;flex-wrap:wrap;gap:6px}figure{margin:0}
figure img{display:block;width:192px}figcaption{font-size:11px;color:#666}
.legend span{display:inline-block;margin-right:16px}video,#replay-video{max-width:100%}"""


def write_report(run_dir: str | Path, capture_dir: str | Path, run_state: dict | None = None) -> Path:
    """Write ``run_dir/report.html`` from ``analysis/``, ``asset/`` and the capture."""
    from video2sim.capture import load_transforms
    from video2sim.metrics import evaluate_scene

    run_dir = Path(run_dir)
    analysis_dir, asset = run_dir / "analysis", run_dir / "asset"
    from video2sim.poses import analysed_capture

    cap = analysed_capture(load_transforms(capture_dir), analysis_dir)
    analysis = _read_json(analysis_dir / "analysis.json")
    sim_check = _read_json(asset / "sim_check.json")
    asset_json = _read_json(asset / "asset.json") or {}
    history = _read_json(analysis_dir / "losses.json") or []
    gt_eval = evaluate_scene(analysis_dir, capture_dir) if cap.ground_truth else None
    rows = part_rows(analysis, sim_check, gt_eval)

    passed = None if sim_check is None else bool(sim_check["passed"])
    verdict = ("<span class='pass'>sim check passed</span>" if passed else
               "<span class='fail'>sim check FAILED</span>" if passed is False else "no sim check")
    failures = "".join(f"<li>{html.escape(f)}</li>" for f in (sim_check or {}).get("failures", []))
    stages = (run_state or {}).get("stages", {})
    stage_rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v.get('seconds', '—')}</td></tr>" for k, v in stages.items())
    thumbs = "".join(f'<figure class="frame"><img src="{_jpeg_uri(cap.image(int(t)))}" alt="input {t}">'
                     f"<figcaption>frame {t}</figcaption></figure>"
                     for t in np.unique(np.linspace(0, cap.num_frames - 1, 6).round().astype(int)))
    files = [asset / name for name in (asset_json.get("formats") or {}).values()]
    files += [asset / "asset.json", asset / "sim_check.json", analysis_dir / "analysis.json"]
    rels = [html.escape(str(p.relative_to(run_dir))) for p in files if p.exists()]
    file_links = "".join(f'<li><a class="asset-file" href="{r}">{r}</a></li>' for r in rels)
    gt_note = ""
    if gt_eval:
        gt_note = (f"<p>Scored against the capture's ground truth ({html.escape(gt_eval['category'])}): "
                   f"{gt_eval['false_positives']} false positive part(s).</p>")
    timing = analysis.get("timing", {})
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>video2sim report — {html.escape(cap.root.name)}</title>
<style>{CSS}</style></head><body>
<h1>video2sim report: {html.escape(cap.root.name)}</h1>
<section id="summary"><p>{verdict} · {len(rows)} moving part(s) · {cap.num_frames} frames {cap.width}×{cap.height}
· analysis {html.escape(str(analysis.get('optimise', {}).get('preset', 'init-only')))}
({timing.get('total_s', timing.get('wall_s', 0)):.0f} s)</p>
<ul class="failures">{failures}</ul>
<table id="stages"><tr><th>stage</th><th>seconds</th></tr>{stage_rows}</table></section>
<h2>Input</h2><section id="inputs" class="frames">{thumbs}</section>
<h2>Segmentation and joint axes</h2>
<p class="legend"><span style="color:rgb{RED}">&#x2192; rotation axis</span>
<span style="color:rgb{GREEN}">&#x2192; translation direction</span></p>
<section id="segmentation" class="frames">{segmentation_strip(cap, analysis_dir, analysis)}</section>
<h2>Parts</h2><section id="parts">{parts_table(rows, gt_eval is not None)}{gt_note}</section>
<h2>Optimisation losses</h2><section id="losses">{loss_svg(history)}</section>
<h2>Replay in MuJoCo</h2><section id="replay">{_video_html(asset, sim_check)}</section>
<h2>Files</h2><section id="files"><ul>{file_links}</ul></section>
</body></html>
"""
    path = run_dir / "report.html"
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(path)
    return path
