"""The motion of a run as a small animation in the HTML report (``redlink analyze --report``).

:func:`animation_data` decimates a run's recorded configurations to at most ``max_frames``
frames and draws each with the core's forward kinematics (every joint of every leg, the end
effector), with the desired path, the target and the end-effector trail; :func:`animation_html`
turns that into one ``<section>`` with an SVG drawing, a time slider and a play/pause button,
driven by a short inline script (no network, no library). Coordinates in the page are SVG user
units: ``u = (x - x0) * scale``, ``v = (y0 - y) * scale`` (y up in the world, down in SVG),
with ``x0``, ``y0``, ``scale`` on the ``<svg>`` element (``data-x0``, ``data-y0``,
``data-scale``) so a test can check a drawn point against the bag.

The page script exposes ``window.redlinkAnimations[i]`` with ``frame`` (the shown frame),
``count``, ``show(k)``, ``play()``, ``pause()``, ``playing``.
"""

from __future__ import annotations

import html
import json
import math

import numpy as np

#: Frames in the page at most (the recorded steps decimated evenly).
MAX_FRAMES = 400
#: SVG drawing width (user units = CSS px at 100 %).
WIDTH = 480.0


def animation_data(run, max_frames: int = MAX_FRAMES) -> dict | None:
    """The animation of ``run`` (:class:`redlink.analysis.loaders.RunData`) as a JSON-able
    dict, or None when the run has no joint states or no mechanism to draw them with."""
    if run.q is None or run.t is None or run.mechanism is None or len(run.t) == 0:
        return None
    mech = run.mechanism
    n = len(run.t)
    idx = np.unique(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int))
    legs_per_frame, ee = [], []
    closed = hasattr(mech, "k_a")
    for k in idx:
        pts = np.asarray(mech.joint_positions(np.asarray(run.q[k], float)))
        if closed:      # [leg a..., P, leg b reversed...]: two legs meeting at P
            ka = mech.k_a
            legs = [pts[: ka + 2], pts[ka + 1:][::-1]]
            end = pts[ka + 1]
        else:
            legs = [pts]
            end = pts[-1]
        legs_per_frame.append([leg.tolist() for leg in legs])
        ee.append([float(end[0]), float(end[1])])
    target = None
    path: list = []
    if run.has_cartesian and run.x_des is not None:
        tx, xd = np.asarray(run.t_x), np.asarray(run.x_des)
        j = np.clip(np.searchsorted(tx, np.asarray(run.t)[idx]), 0, len(tx) - 1)
        target = xd[j].tolist()
        pj = np.unique(np.linspace(0, len(xd) - 1, min(1000, len(xd))).round().astype(int))
        path = xd[pj].tolist()
    every = [p for legs in legs_per_frame for leg in legs for p in leg] + path
    xs, ys = [p[0] for p in every], [p[1] for p in every]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-6)
    margin = 0.08 * span
    x0, x1, y0, y1 = min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin
    scale = WIDTH / (x1 - x0)
    return {"name": run.name or "run", "t": [float(v) for v in np.asarray(run.t)[idx]], "steps": idx.tolist(),
            "legs": legs_per_frame, "ee": ee, "target": target, "path": path,
            "x0": x0, "y0": y1, "scale": scale, "width": WIDTH, "height": (y1 - y0) * scale,
            "duration": float(run.t[-1] - run.t[0]) if n > 1 else 0.0}


_SCRIPT = r"""
(function () {
  const NS = "http://www.w3.org/2000/svg";
  window.redlinkAnimations = window.redlinkAnimations || [];
  for (const box of document.querySelectorAll("section.redlink-animation")) {
    if (box.dataset.ready) continue;
    box.dataset.ready = "1";
    const d = JSON.parse(box.querySelector("script[type='application/json']").textContent);
    const svg = box.querySelector("svg"), slider = box.querySelector("input[type=range]");
    const button = box.querySelector("button"), label = box.querySelector(".time");
    const u = (p) => (p[0] - d.x0) * d.scale, v = (p) => (d.y0 - p[1]) * d.scale;
    const pts = (list) => list.map((p) => u(p).toFixed(3) + "," + v(p).toFixed(3)).join(" ");
    const make = (tag, attrs) => {
      const e = document.createElementNS(NS, tag);
      for (const k in attrs) e.setAttribute(k, attrs[k]);
      svg.appendChild(e);
      return e;
    };
    if (d.path.length > 1) make("polyline", {points: pts(d.path), class: "path"});
    const trail = make("polyline", {class: "trail", points: ""});
    const legs = d.legs[0].map(() => make("polyline", {class: "link"}));
    const joints = [];
    const target = d.target ? make("circle", {r: 4, class: "target"}) : null;
    const ee = make("circle", {r: 5, class: "ee"});
    const a = {frame: 0, count: d.t.length, playing: false, timer: null, data: d};
    a.show = function (k) {
      k = Math.max(0, Math.min(d.t.length - 1, Math.round(k)));
      a.frame = k;
      d.legs[k].forEach((leg, i) => legs[i].setAttribute("points", pts(leg)));
      const all = d.legs[k].flatMap((leg) => leg.slice(0, -1));
      while (joints.length < all.length) joints.push(make("circle", {r: 3, class: "joint"}));
      joints.forEach((c, i) => {
        const p = all[i];
        c.setAttribute("visibility", p ? "visible" : "hidden");
        if (p) { c.setAttribute("cx", u(p)); c.setAttribute("cy", v(p)); }
      });
      ee.setAttribute("cx", u(d.ee[k])); ee.setAttribute("cy", v(d.ee[k]));
      if (target) { target.setAttribute("cx", u(d.target[k])); target.setAttribute("cy", v(d.target[k])); }
      trail.setAttribute("points", pts(d.ee.slice(0, k + 1)));
      slider.value = k;
      label.textContent = "t = " + d.t[k].toFixed(3) + " s";
    };
    a.pause = function () {
      a.playing = false; clearInterval(a.timer); a.timer = null; button.textContent = "play";
    };
    a.play = function () {
      if (a.frame >= d.t.length - 1) a.show(0);
      a.playing = true; button.textContent = "pause";
      const period = Math.max(15, 1000 * d.duration / Math.max(1, d.t.length - 1));  // the run's pace
      a.timer = setInterval(() => {
        if (a.frame >= d.t.length - 1) { a.pause(); return; }
        a.show(a.frame + 1);
      }, period);
    };
    // Several runs on one page move in step: showing a frame shows every other run at the
    // same time (its nearest frame at or before it).
    a.showTime = function (t) {
      let k = 0;
      while (k + 1 < d.t.length && d.t[k + 1] <= t + 1e-12) k++;
      a.show(k);
    };
    const inner = a.show;
    a.show = function (k) {
      inner(k);
      for (const b of window.redlinkAnimations) if (b !== a) b.showOwn(d.t[a.frame]);
    };
    a.showOwn = (t) => { const keep = a.show; a.show = inner; a.showTime(t); a.show = keep; };
    slider.addEventListener("input", () => { a.pause(); a.show(Number(slider.value)); });
    button.addEventListener("click", () => (a.playing ? a.pause() : a.play()));
    inner(0);
    window.redlinkAnimations.push(a);
  }
})();
"""

_STYLE = """
section.redlink-animation { display: inline-block; margin: 0.5em; vertical-align: top; }
section.redlink-animation svg { background: #fafafa; border: 1px solid #ccc; }
section.redlink-animation .link { fill: none; stroke: #3573d9; stroke-width: 4; stroke-linejoin: round; }
section.redlink-animation .joint { fill: #ddd; stroke: #555; }
section.redlink-animation .ee { fill: #1a9a3a; }
section.redlink-animation .target { fill: none; stroke: #e0338f; stroke-width: 2; }
section.redlink-animation .path { fill: none; stroke: #999; stroke-dasharray: 4 3; }
section.redlink-animation .trail { fill: none; stroke: #1a9a3a; stroke-opacity: 0.6; }
"""


def animation_html(data: dict) -> str:
    """One self-contained ``<section>`` (SVG, slider, play/pause, the frames as JSON)."""
    text = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    n = len(data["t"])
    return (f'<section class="redlink-animation"><h3>{html.escape(data["name"])}</h3>'
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{data["width"]:.0f}" height="{data["height"]:.0f}" '
            f'viewBox="0 0 {data["width"]:.3f} {data["height"]:.3f}" data-x0="{data["x0"]!r}" '
            f'data-y0="{data["y0"]!r}" data-scale="{data["scale"]!r}"></svg><br>'
            f'<button type="button">play</button> <input type="range" min="0" max="{n - 1}" value="0" step="1" '
            f'style="width: 60%"> <span class="time"></span>'
            f'<script type="application/json">{text}</script></section>')


def animations_block(datas: list[dict]) -> str:
    """The report's "Motion" part: every animation, its style and the one script."""
    if not datas:
        return ""
    return ("<h2>Motion</h2><style>" + _STYLE + "</style>" + "".join(animation_html(d) for d in datas)
            + "<script>" + _SCRIPT + "</script>")


def finite(data: dict) -> bool:
    """True when every drawn number is finite (JSON has no NaN)."""
    return all(math.isfinite(c) for legs in data["legs"] for leg in legs for p in leg for c in p)
