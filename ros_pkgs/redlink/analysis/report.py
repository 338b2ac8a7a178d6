"""Tables (text, CSV, JSON) and the self-contained HTML report of ``redlink analyze``.

The text table, the CSV and the JSON carry the same numbers: CSV and JSON at full
precision (``repr`` of the float), the text table rounded to 4 significant digits.
CSV layout (one row per metric, lists as ``key[i]``, mappings as ``key.name``)::

    metric,unit,<run name>[,<run name> ...]

JSON: :meth:`redlink.analysis.metrics.Metrics.to_json` for one run; for several
``{"schema": "redlink.analysis.compare/1", "runs": [<one run>, ...]}``.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

from .metrics import METRIC_KEYS, METRICS, Metrics

__all__ = ["format_value", "format_table", "format_compare", "to_csv", "to_json_text",
           "write_html", "format_rows", "rows_to_csv", "COMPARE_SCHEMA"]

COMPARE_SCHEMA = "redlink.analysis.compare/1"


def format_value(v: Any, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        if v == 0.0:
            return "0"
        a = abs(v)
        if 1e-3 <= a < 1e5:
            return f"{v:.{digits}g}"
        return f"{v:.{digits - 1}e}"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        if len(v) > 8:
            return "[" + ", ".join(format_value(x, digits) for x in v[:8]) + f", … ({len(v)})]"
        return "[" + ", ".join(format_value(x, digits) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {format_value(x, digits)}" for k, x in v.items()) or "-"
    return str(v)


def format_rows(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A plain aligned text table."""
    cells = [[str(h) for h in header]] + [[c if isinstance(c, str) else format_value(c) for c in r]
                                          for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = []
    for j, r in enumerate(cells):
        lines.append("  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r)))
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _json_metrics(m: Metrics) -> dict:
    return m.to_json()["metrics"]


def format_table(m: Metrics) -> str:
    """Metric, value, unit; then what was skipped and the problems."""
    values = _json_metrics(m)
    rows = [(k, format_value(values[k]), u) for k, u, _ in METRICS]
    out = [f"{m.name}  ({m.source})", format_rows(("metric", "value", "unit"), rows)]
    out += _footer([m])
    return "\n".join(out)


def _footer(ms: Sequence[Metrics]) -> list[str]:
    out = []
    for m in ms:
        label = m.name if len(ms) > 1 else ""
        for p in m.problems:
            out.append(f"problem{' [' + label + ']' if label else ''}: {p}")
        for s in m.skipped:
            out.append(f"skipped{' [' + label + ']' if label else ''}: {s}")
        for s in m.notes:
            out.append(f"note{' [' + label + ']' if label else ''}: {s}")
    return out


def _labels(ms: Sequence[Metrics]) -> list[str]:
    labels, seen = [], {}
    for m in ms:
        base = m.name or Path(m.source).name
        seen[base] = seen.get(base, 0) + 1
        labels.append(base if seen[base] == 1 else f"{base}#{seen[base]}")
    return labels


def format_compare(ms: Sequence[Metrics]) -> str:
    """The runs side by side, one column each."""
    vals = [_json_metrics(m) for m in ms]
    rows = [[k] + [format_value(v[k]) for v in vals] + [u] for k, u, _ in METRICS]
    labels = _labels(ms)
    out = [format_rows(["metric", *labels, "unit"], rows)]
    out += [f"{lab}: {m.source}" for lab, m in zip(labels, ms)]
    out += _footer(ms)
    return "\n".join(out)


def rows_to_csv(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if c is None else (repr(c) if isinstance(c, float) else c) for c in r])
    return buf.getvalue()


def to_csv(ms: Metrics | Sequence[Metrics]) -> str:
    """CSV of one run or several side by side (same numbers as the JSON)."""
    ms = [ms] if isinstance(ms, Metrics) else list(ms)
    flats = [m.flat() for m in ms]
    keys: list[tuple[str, str]] = []
    seen = set()
    for f in flats:
        for k, u, _ in f:
            if k not in seen:
                seen.add(k)
                keys.append((k, u))
    # keep the schema order even when runs have different joint counts
    order = {k: i for i, k in enumerate(METRIC_KEYS)}
    keys.sort(key=lambda ku: (order[ku[0].split("[")[0].split(".")[0]], ku[0]))
    lookup = [{k: v for k, _, v in f} for f in flats]
    rows = [[k, u, *[d.get(k) for d in lookup]] for k, u in keys]
    return rows_to_csv(["metric", "unit", *_labels(ms)], rows)


def to_json_text(ms: Metrics | Sequence[Metrics]) -> str:
    if isinstance(ms, Metrics):
        return json.dumps(ms.to_json(), indent=2)
    return json.dumps({"schema": COMPARE_SCHEMA, "runs": [m.to_json() for m in ms]}, indent=2)


def _img(path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(Path(path).stem)}" src="data:image/png;base64,{data}">'


def write_html(ms: Metrics | Sequence[Metrics], figures: Sequence[Path], path: str | Path,
               title: str | None = None, runs: Sequence[Any] = ()) -> Path:
    """One self-contained page: the metrics table, the motion of each of ``runs`` (RunData)
    animated (:mod:`redlink.analysis.animation`) and every figure embedded as base64."""
    from .animation import animation_data, animations_block
    motion = animations_block([d for d in (animation_data(r) for r in runs) if d is not None])
    ms = [ms] if isinstance(ms, Metrics) else list(ms)
    labels = _labels(ms)
    vals = [_json_metrics(m) for m in ms]
    title = title or ("redlink analysis: " + ", ".join(labels))
    head = "".join(f"<th>{html.escape(lab)}</th>" for lab in labels)
    body = []
    for k, u, desc in METRICS:
        cells = "".join(f"<td>{html.escape(format_value(v[k]))}</td>" for v in vals)
        body.append(f'<tr><td title="{html.escape(desc)}"><code>{k}</code></td>{cells}<td>{html.escape(u)}</td></tr>')
    notes = "".join(f"<li>{html.escape(s)}</li>" for s in _footer(ms))
    sources = "".join(f"<li><b>{html.escape(lab)}</b>: {html.escape(m.source)}</li>" for lab, m in zip(labels, ms))
    figs = "".join(f"<figure>{_img(f)}<figcaption>{html.escape(Path(f).stem)}</figcaption></figure>"
                   for f in figures)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1100px; }}
table {{ border-collapse: collapse; font-size: 0.9em; }}
td, th {{ border: 1px solid #ccc; padding: 2px 8px; text-align: right; }}
td:first-child {{ text-align: left; }}
figure {{ display: inline-block; margin: 0.5em; }} img {{ max-width: 100%; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<ul>{sources}</ul>
<table><tr><th>metric</th>{head}<th>unit</th></tr>
{''.join(body)}
</table>
<ul>{notes}</ul>
{motion}
<h2>Figures</h2>
{figs or '<p>no figures</p>'}
<p>Definitions of the metrics: <code>redlink.analysis.metrics</code> (docs/experiments.md).</p>
</body></html>
"""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path
