"""A learned model's report (``MODEL_DIR/report/``, ``obik report``, ``GET /v1/model/report``): an ``index.html``
and its figures, so that a person checking a model can look rather than read.

- ``keypoints_<camera>.png``: each camera's reference image with the model's keypoints, a disc in its body's
  colour, unassigned ones a grey cross (the paper's Fig. 1), and a magenta ring about each surface the depth
  check found moving as no body does (``unseen_surface`` diagnostics);
- ``dissimilarity.png``: the dissimilarity matrix ``q`` sorted by cluster, white lines between clusters (Fig. 3);
- ``dendrogram.png``: the complete-linkage dendrogram (its last merges) with the cut at the threshold (Fig. 2),
  heights as -log10(1 - q) (the merges that matter all have q near 1), and beside it how many clusters of
  ``MIN_CLUSTER`` or more keypoints each cut leaves (the paper's "stable clusters across cutting thresholds");
- ``singular_values.png``: per joint, the singular values of its relative rotations and translations;
- ``chain.png``: the kinematic graph, bodies in their colours, each joint with its type and axis;
- ``joints_truth.png``, where the learning recording was simulated: each joint's values over the learning frames
  against the ground truth, and a table of the errors (:mod:`services.structure.report_truth`);
- the noise estimate, the clustering and what learning could not see (``diagnostics``) in the page.

Images drawn at pixel level (keypoints, the matrix) use OpenCV, so that a pixel's colour is the datum's; the
plots use matplotlib's Agg backend, imported only here."""

from __future__ import annotations

import html
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from services.structure.export import body_colour
from services.structure.model_codec import Model
from services.structure.report_truth import AgainstTruth, against_truth
from services.structure.report_truth import plot as truth_plot

UNASSIGNED = (128, 128, 128)  # RGB
UNSEEN = (255, 0, 255)  # RGB: the ring about an unseen surface
MATRIX_MAX = 600  # pixels a side, at most, of the dissimilarity image
DENDROGRAM_LEAVES = 60
MIN_CLUSTER = 10  # keypoints: the learner's smallest body


def rgb8(k: int) -> tuple[int, int, int]:
    """Body ``k``'s colour as 8-bit RGB (the export's colour)."""
    r, g, b, _ = body_colour(k)
    return round(r * 255), round(g * 255), round(b * 255)


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return bytes(buf)


def keypoint_image(model: Model, camera: int) -> np.ndarray | None:
    """Camera ``camera``'s reference RGB with its keypoints drawn (RGB, uint8), None without a reference."""
    png = model.reference.get(f"{model.camera_ids[camera]}_rgb")
    if png is None:
        return None
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    on = np.flatnonzero(model.camera == camera)
    pixels = {i: (round(float(model.uv[i, 0])), round(float(model.uv[i, 1]))) for i in on}
    for i in on:  # the unassigned first, under the assigned
        if model.kinematics.body[i] < 0:
            cv2.drawMarker(rgb, pixels[i], UNASSIGNED, cv2.MARKER_TILTED_CROSS, 6, 1)
    for i in on:
        if (b := int(model.kinematics.body[i])) >= 0:
            cv2.circle(rgb, pixels[i], 3, rgb8(b), -1, cv2.LINE_8)
    for d in model.doc.get("diagnostics", []):
        e = d.get("evidence", {})
        if d["kind"] == "unseen_surface" and e.get("camera") == model.camera_ids[camera]:
            radius = round(np.sqrt(e.get("pixels", 0) / np.pi)) + 6
            cv2.circle(rgb, (round(e["pixel_u"]), round(e["pixel_v"])), radius, UNSEEN, 2, cv2.LINE_8)
    return rgb


def dissimilarity_image(q_sorted: np.ndarray, labels_sorted: np.ndarray) -> np.ndarray:
    """``q`` sorted by cluster as an image (RGB): dark = alike, bright = apart (viridis), white lines between
    clusters; at most MATRIX_MAX pixels a side (nearest-neighbour scaling)."""
    n = len(q_sorted)
    side = min(n, MATRIX_MAX)
    idx = (np.arange(side) * n) // side
    q = np.nan_to_num(np.asarray(q_sorted)[np.ix_(idx, idx)].astype(np.float32), nan=1.0)
    img = cv2.applyColorMap(np.clip(q * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    lab = np.asarray(labels_sorted)[idx]
    for k in np.flatnonzero(np.diff(lab) != 0) + 1:
        img[k, :] = 255
        img[:, k] = 255
    return img


def _surprise(q: np.ndarray) -> np.ndarray:
    """-log10(1 - q), 1 - q floored at 1e-16 (monotonic in q: the dendrogram keeps its shape)."""
    return -np.log10(np.maximum(1.0 - np.asarray(q, np.float64), 1e-16))


def _figure_png(fig: Any) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    return buf.getvalue()


def _plots(model: Model, figures: Mapping[str, np.ndarray], truth: list[AgainstTruth]) -> dict[str, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from scipy.cluster import hierarchy

    out = {}
    doc = model.doc
    if "linkage" in figures and len(figures["linkage"]):
        fig = Figure(figsize=(11, 3.5))
        ax, curve = fig.subplots(1, 2, width_ratios=(3, 2))
        threshold = float(doc["clustering"]["threshold"])
        Z = np.array(figures["linkage"], np.float64)
        Z[:, 2] = _surprise(Z[:, 2])  # q crowds against 1 where it matters: plotted as -log10(1 - q)
        cut = float(_surprise(np.array([threshold]))[0])
        hierarchy.dendrogram(Z, ax=ax, truncate_mode="lastp", p=DENDROGRAM_LEAVES, color_threshold=cut, no_labels=True)
        ax.axhline(cut, color="k", linestyle="--", linewidth=1)
        ax.set_ylabel("-log10(1 - q)")
        ax.set_title(f"complete linkage (last {DENDROGRAM_LEAVES} merges), cut at q = {threshold:g}")
        cuts = np.linspace(0.3, max(float(Z[:, 2].max()), cut + 1), 40)
        sizes = [np.bincount(hierarchy.fcluster(Z, c, "distance")) for c in cuts]
        curve.plot(cuts, [int((n >= MIN_CLUSTER).sum()) for n in sizes], drawstyle="steps-post")
        curve.axvline(cut, color="k", linestyle="--", linewidth=1)
        curve.set_xlabel("cut, -log10(1 - q)")
        curve.set_title(f"clusters of {MIN_CLUSTER}+ keypoints against the cut")
        out["dendrogram.png"] = _figure_png(fig)
    if doc["joints"]:
        fig = Figure(figsize=(10, 3.2))
        fig.suptitle("singular values of each joint's relative motion")
        axes = fig.subplots(1, 2)
        names = [j["name"] for j in doc["joints"]]
        for ax, key, title in zip(
            axes,
            ("rotation_singular_values", "translation_singular_values"),
            ("rotations", "translations"),
            strict=True,
        ):
            sv = np.array([j["fit"][key] for j in doc["joints"]], float)
            x = np.arange(len(names))
            for k in range(sv.shape[1]):
                ax.bar(x + (k - 1) * 0.27, np.maximum(sv[:, k], 1e-6), 0.27, label=f"sigma {k + 1}")
            ax.set_yscale("log")
            ax.set_xticks(x, names, rotation=45, ha="right")
            ax.set_title(title)
        axes[0].legend(fontsize=7)
        out["singular_values.png"] = _figure_png(fig)
    out["chain.png"] = _chain_png(model, Figure)
    if truth:
        out["joints_truth.png"] = _figure_png(truth_plot(truth, Figure))
    return out


def _chain_png(model: Model, figure: Any) -> bytes:
    """The kinematic graph: the base at the top, each body below its parent, joints labelled."""
    doc = model.doc
    parent = {j["child"]: j for j in doc["joints"]}
    depth: dict[int, int] = {}
    for b in doc["chain"]:
        depth[b] = 0 if b not in parent else depth[parent[b]["parent"]] + 1
    unconnected = list(doc.get("unconnected_bodies", []))
    rows: dict[int, list[int]] = {}
    for b in doc["chain"]:
        rows.setdefault(depth[b], []).append(b)
    width = max([len(r) for r in rows.values()] + [len(unconnected), 1])
    fig = figure(figsize=(max(3.0, 2.2 * width), 1.1 * (len(rows) + bool(unconnected)) + 0.5))
    ax = fig.subplots()
    ax.axis("off")
    where = {}
    for d, bodies in rows.items():
        for k, b in enumerate(bodies):
            where[b] = ((k + 0.5) / len(bodies), -d)
    for k, b in enumerate(unconnected):
        where[b] = ((k + 0.5) / len(unconnected), -len(rows))
    for b, j in parent.items():
        (x0, y0), (x1, y1) = where[j["parent"]], where[b]
        ax.annotate("", (x1, y1 + 0.25), (x0, y0 - 0.25), arrowprops={"arrowstyle": "->"})
        axis = ", ".join(f"{a:+.2f}" for a in j["axis"])
        ax.text((x0 + x1) / 2 + 0.01, (y0 + y1) / 2, f"{j['name']}: {j['type']}\naxis ({axis})", fontsize=7)
    for b, (x, y) in where.items():
        count = next((body["keypoints"] for body in doc["bodies"] if body["id"] == b), 0)
        tag = "base" if b == doc["chain"][0] else ("unconnected" if b in unconnected else "")
        ax.text(
            x,
            y,
            f"body {b} {tag}\n{count} keypoints",
            ha="center",
            va="center",
            fontsize=8,
            bbox={"boxstyle": "round", "facecolor": tuple(c / 255 for c in rgb8(b)), "alpha": 0.9},
        )
    ax.set_xlim(-0.05, 1.05)
    ax.set_ylim(-(len(rows) + bool(unconnected)) + 0.4, 0.6)
    return _figure_png(fig)


def inline(files: Mapping[str, bytes]) -> str:
    """The report as one HTML page, its images inline (``data:`` URIs): what the gateway serves."""
    import base64

    page = files["index.html"].decode()
    for name, data in files.items():
        if name.endswith(".png"):
            uri = "data:image/png;base64," + base64.b64encode(data).decode()
            page = page.replace(f'src="{html.escape(name)}"', f'src="{uri}"')
    return page


def build(model: Model, figures: Mapping[str, np.ndarray] | None = None) -> dict[str, bytes]:
    """The report's files by name: ``index.html`` and the figures it shows (module docstring). ``figures``:
    the model's ``figures-<version>.npz`` arrays (without them, no dendrogram or matrix)."""
    figures = figures or {}
    files: dict[str, bytes] = {}
    for ci, cid in enumerate(model.camera_ids):
        img = keypoint_image(model, ci)
        if img is not None:
            files[f"keypoints_{cid}.png"] = _png(img)
    if "q_sorted" in figures and "q_order" in figures and "labels" in figures:
        labels = np.asarray(figures["labels"])[np.asarray(figures["q_order"])]
        files["dissimilarity.png"] = _png(dissimilarity_image(figures["q_sorted"], labels))
    truth = against_truth(model.doc["joints"], figures)
    files |= _plots(model, figures, truth)
    files["index.html"] = _page(model, [n for n in files if n.endswith(".png")], truth).encode()
    return files


def _page(model: Model, images: list[str], truth: list[AgainstTruth]) -> str:
    doc = model.doc
    e = html.escape
    joints = "".join(
        f"<tr><td>{e(j['name'])}</td><td>{e(j['type'])}</td><td>{j['parent']} &rarr; {j['child']}</td>"
        f"<td>{', '.join(f'{a:+.3f}' for a in j['axis'])}</td><td>{j['range'][0]:+.3f} .. {j['range'][1]:+.3f}</td>"
        f"<td>{j['fit']['residual_mm']:.2f} / {j['fit']['noise_mm']:.2f}</td></tr>"
        for j in doc["joints"]
    )
    notes = "".join(f"<li><b>{e(d['kind'])}</b>: {e(d['message'])}</li>" for d in doc.get("diagnostics", []))
    bodies = "".join(
        f'<span style="background:rgb{rgb8(b["id"])};padding:2px 6px;margin:2px">body {b["id"]}: {b["keypoints"]}'
        f"{' (stationary)' if b['stationary'] else ''}</span>"
        for b in doc["bodies"]
    )
    truth_rows = "".join(
        f"<tr><td>{e(t.joint)}</td><td>{e(t.truth)}</td><td>{t.median:.3f} / {t.p95:.3f} {t.unit}</td></tr>"
        for t in truth
    )
    truth_table = (
        "<h2>Against ground truth</h2><table><tr><th>joint</th><th>true joint</th><th>error median / p95</th></tr>"
        f"{truth_rows}</table>"
        if truth
        else ""
    )
    c = doc["clustering"]
    figs = "".join(f'<figure><img src="{e(n)}" alt="{e(n)}"><figcaption>{e(n)}</figcaption></figure>' for n in images)
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>obik model {e(model.version)}</title>"
        "<style>body{font-family:sans-serif;margin:2em}img{max-width:100%}td,th{padding:2px 8px}</style></head><body>"
        f"<h1>obik model {e(model.version)}</h1>"
        f"<p>{len(doc['bodies'])} bodies, {len(doc['joints'])} joints; clustering {e(str(c['method']))}"
        f" (gamma {c['gamma']}, threshold {c['threshold']}): {c['clusters']} clusters, {c['unassigned']} keypoints"
        f" unassigned; noise {doc['noise']['median_sigma_mm']:.2f} mm per axis (median, {e(doc['noise']['source'])}).</p>"
        f"<p>{bodies}</p><table><tr><th>joint</th><th>type</th><th>bodies</th><th>axis</th><th>range</th>"
        f"<th>residual / noise mm</th></tr>{joints}</table>{truth_table}"
        f"<h2>What learning could not see</h2><ul>{notes or '<li>nothing reported</li>'}</ul>{figs}</body></html>"
    )
