"""``mospa report DIR``: one self-contained HTML page for a run or a sweep, readable offline.

Everything the page shows is inside the file: CSS inline, plots as base64 PNGs, clips as
base64 ``data:`` videos (GIFs and still pictures as images), no script or style from anywhere
else, so it can be mailed, attached to an issue or opened on a machine with no network.

A **run folder** (written by ``mospa train`` / ``mospa run``) gives

- its ``config.yaml`` (collapsible) and ``run.json``;
- the loss and metric curves of ``metrics.csv`` (one small plot per quantity, train and val
  together);
- the evaluation table of every ``eval.json`` found in the folder, in ``eval/`` below it, or
  given with ``--eval`` (``eval.md`` when there is no JSON);
- the clips rendered during training (``media/**``, see :mod:`mospa.media.callback`) and any
  video, GIF or picture given with ``--media``.

A **sweep folder** (``mospa sweep run``) gives the sweep's table and plots from
:func:`mospa.sweeps.summary.make_report` (which also refreshes ``report.md``), the missing and
failed runs, and the validation loss of every run in one plot.

An **eval folder** (``mospa eval --out``) gives its table (and config).

Videos are embedded as they are (MP4/H.264 as written by :mod:`mospa.media.render`; WebM and
GIF also work). A small script at the end of the page counts the videos that loaded into
``document.body.dataset.videosReady`` (and those that failed into ``videosFailed``); opened as
``report.html#selftest`` it also plays each muted and counts those that advanced
(``videosPlayed``): the test suite reads these in a headless Chromium.
"""

from __future__ import annotations

import base64
import csv
import datetime as _dt
import html
import io
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from mospa.sweeps.spec import format_value
from mospa.sweeps.summary import make_report
from mospa.utils.io import write_text_atomic

VIDEO_TYPES = {".mp4": "video/mp4", ".m4v": "video/mp4", ".webm": "video/webm", ".ogv": "video/ogg"}
IMAGE_TYPES = {".gif": "image/gif", ".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
               ".webp": "image/webp"}
CAPTIONS_FILE = "captions.json"


class ReportError(ValueError):
    """The folder cannot be reported on (the message names it and says what was expected)."""


# ------------------------------------------------------------------ what the folder is
def _is_run(d: Path) -> bool:
    return (d / "metrics.csv").is_file() or (d / "run.json").is_file() or (d / "checkpoints").is_dir()


def folder_kind(path: str | Path) -> str:
    """``run``, ``sweep`` or ``eval``; :class:`ReportError` when it is none of them."""
    d = Path(path)
    if not d.exists():
        raise ReportError(f"{d} does not exist")
    if not d.is_dir():
        raise ReportError(f"{d} is not a folder (give a run folder or a sweep folder)")
    if (d / "sweep.json").is_file():
        return "sweep"
    if _is_run(d):
        return "run"
    if any(d.glob("*/status.json")) or any(_is_run(p.parent) for p in d.glob("*/eval.json")):
        return "sweep"
    if (d / "eval.json").is_file() or (d / "eval.md").is_file():
        return "eval"
    inner = sorted(p.parent.name for p in d.glob("*/metrics.csv"))[:5]
    evals = sorted(p.parent.name for p in d.glob("*/eval.json"))[:1]
    hint = f"; run folders inside it: {', '.join(inner)}" if inner else ""
    if inner and evals:
        hint += f" (try: mospa report {d / inner[0]} --eval {d / evals[0]})"
    raise ReportError(
        f"{d} is neither a run folder (metrics.csv, run.json or checkpoints/, from mospa train) nor a "
        f"sweep folder (sweep.json or run folders with eval.json, from mospa sweep run) nor an eval "
        f"folder (eval.json){hint}"
    )


# ------------------------------------------------------------------ small HTML helpers
def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def _fmt(v: float | None, like: float | None = None) -> str:
    """3 decimals, 1 from 1000 up (as the sweep report); ``like``: with the decimals of that
    value (a CI is written with its mean's)."""
    if v is None or not math.isfinite(v):
        return "–"
    digits = 1 if abs(v if like is None else like) >= 1000 else 3
    out = f"{v:.{digits}f}"
    return out[1:] if out.startswith("-") and float(out) == 0 else out


def _num(x: object) -> float | None:
    if isinstance(x, bool) or x is None or x == "":
        return None
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _inline_md(text: str) -> str:
    """A markdown cell as HTML: escaped, with ``**bold**`` and ``code`` kept."""
    out = _e(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", out)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", out)


def markdown_tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """Every pipe table of a markdown text as (header cells, rows of cells); ``\\|`` is a
    literal bar inside a cell."""
    tables = []
    lines = text.splitlines()
    i = 0

    def cells(line: str) -> list[str]:
        body = line.strip()
        body = body[1:] if body.startswith("|") else body
        body = body[:-1] if body.endswith("|") and not body.endswith("\\|") else body
        parts = re.split(r"(?<!\\)\|", body)
        return [p.strip().replace("\\|", "|") for p in parts]

    while i < len(lines) - 1:
        head, rule = lines[i].strip(), lines[i + 1].strip()
        if head.startswith("|") and re.fullmatch(r"\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?", rule):
            header = cells(head)
            rows = []
            i += 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append(cells(lines[i]))
                i += 1
            tables.append((header, rows))
        else:
            i += 1
    return tables


def html_table(header: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "", markdown: bool = False) -> str:
    """An HTML table; cells are escaped (``markdown``: with bold and code kept)."""
    fmt = _inline_md if markdown else _e
    out = [f'<div class="scroll"><table class="{_e(cls)}"><thead><tr>']
    out += [f"<th>{fmt(h)}</th>" for h in header]
    out.append("</tr></thead><tbody>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{fmt(c)}</td>" for c in r) + "</tr>")
    out.append("</tbody></table></div>")
    return "".join(out)


def _section(title: str, body: str, anchor: str) -> str:
    return f'<section id="{_e(anchor)}"><h2>{_e(title)}</h2>{body}</section>'


def _details(summary: str, body: str, open_: bool = False) -> str:
    return f"<details{' open' if open_ else ''}><summary>{_e(summary)}</summary>{body}</details>"


# ------------------------------------------------------------------ curves
def read_metrics_csv(path: Path) -> dict[str, list[tuple[float | None, float | None, float]]]:
    """``metrics.csv`` (Lightning's CSVLogger) as column -> [(epoch, step, value)], numbers only."""
    out: dict[str, list[tuple[float | None, float | None, float]]] = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            epoch, step = _num(row.get("epoch")), _num(row.get("step"))
            for k, v in row.items():
                if k in ("epoch", "step") or k is None:
                    continue
                x = _num(v)
                if x is not None:
                    out.setdefault(k, []).append((epoch, step, x))
    return out


def curve_panels(columns: Iterable[str]) -> dict[str, list[str]]:
    """Which columns share a plot: ``train/X`` and ``val/X`` together (``_epoch`` dropped),
    per-step values on their own, every loss weight in one, the learning rates in one."""
    panels: dict[str, list[str]] = {}
    for c in columns:
        if c.startswith("loss_weight/"):
            key = "loss weights"
        elif c.startswith("lr-") or c == "lr":
            key = "learning rate"
        elif c.endswith("_step"):
            key = re.sub(r"^(train|val|test)/", "", c[: -len("_step")]) + " (per step)"
        else:
            base = c[: -len("_epoch")] if c.endswith("_epoch") else c
            key = re.sub(r"^(train|val|test)/", "", base)
        panels.setdefault(key, []).append(c)
    for cols in panels.values():  # train before val before the rest
        cols.sort(key=lambda c: (0 if c.startswith("train/") else 1 if c.startswith("val/") else 2, c))
    order = ["loss", "loss (per step)"]
    return {k: panels[k] for k in sorted(panels, key=lambda k: (order.index(k) if k in order else len(order),
                                                                  k in ("loss weights", "learning rate"), k))}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def _pyplot():
    import matplotlib  # lazy: matplotlib only when the page has plots

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib, after choosing the Agg backend

    return plt


def curve_plots(metrics_csv: Path) -> list[tuple[str, bytes]]:
    """One PNG per panel of :func:`curve_panels`: x is the epoch when every point has one, else
    the step."""
    data = read_metrics_csv(metrics_csv)
    if not data:
        return []
    plt = _pyplot()
    out = []
    for title, cols in curve_panels(data).items():
        pts = {c: data[c] for c in cols}
        by_epoch = not title.endswith("(per step)") and all(e is not None for c in cols for e, _, _ in pts[c])
        fig, ax = plt.subplots(figsize=(4.3, 2.9))
        for c in cols:
            xs = [(e if by_epoch else s) for e, s, _ in pts[c]]
            ys = [v for e, s, v in pts[c]]
            keep = [(x, y) for x, y in zip(xs, ys) if x is not None]
            if not keep:
                continue
            ax.plot([x for x, _ in keep], [y for _, y in keep], "o-" if len(keep) <= 30 else "-",
                    markersize=3, linewidth=1.3, label=c)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("epoch" if by_epoch else "step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ys_all = [v for c in cols for _, _, v in pts[c]]
        if ys_all and min(ys_all) > 0 and max(ys_all) / min(ys_all) > 100:
            ax.set_yscale("log")
        ax.legend(fontsize=7)
        fig.tight_layout()
        out.append((title, _png(fig)))
        plt.close(fig)
    return out


def _images_grid(items: Sequence[tuple[str, bytes]], cls: str = "plots") -> str:
    return f'<div class="{cls}">' + "".join(
        f'<figure><img alt="{_e(t)}" title="{_e(t)}" src="{data_uri(b, "image/png")}"></figure>'
        for t, b in items) + "</div>"


# ------------------------------------------------------------------ evaluation tables
def eval_table_html(result: dict) -> str:
    """``eval.json``'s rows as a table (mean ± 95% CI; a dash where a row lacks a metric)."""
    rows = [r for r in result.get("rows", []) if isinstance(r, dict)]
    order = [str(m) for m in result.get("metric_order") or []]
    for r in rows:
        for m in r.get("metrics") or {}:
            if m not in order:
                order.append(m)
    keys = []
    for k in order:
        vals = [(r.get("metrics") or {}).get(k) for r in rows]
        if any(isinstance(v, dict) and _num(v.get("mean")) is not None for v in vals):
            keys.append(k)
    body = []
    for r in rows:
        cells = [str(r.get("method", "?"))]
        for k in keys:
            v = (r.get("metrics") or {}).get(k)
            mean = _num(v.get("mean")) if isinstance(v, dict) else _num(v)
            ci = _num(v.get("ci")) if isinstance(v, dict) else None
            cells.append("–" if mean is None else _fmt(mean) + (f" ± {_fmt(ci, like=mean)}" if ci is not None else ""))
        body.append(cells)
    note = []
    for key in ("protocol", "scoring", "checkpoint", "repeats", "clips", "sampling", "evaluator"):
        if result.get(key) is not None:
            v = result[key]
            if isinstance(v, dict):  # checkpoint: {"path", "reason"}
                v = f"{v.get('path')}" + (f" ({v['reason']})" if v.get("reason") else "")
            note.append(f"<b>{_e(key)}</b> {_e(v)}")
    return html_table(["method", *keys], body, cls="eval") + (f'<p class="note">{"; ".join(note)}</p>' if note else "")


def eval_sections(dirs: Sequence[Path], root: Path | None) -> list[tuple[str, str]]:
    """(title, html) per evaluation folder: its eval.json as a table, else eval.md's tables."""
    out = []
    seen: set[Path] = set()
    for d in dirs:
        d = d.resolve()
        if d in seen:
            continue
        seen.add(d)
        title = _rel(d, root)
        js, md = d / "eval.json", d / "eval.md"
        result = None
        if js.is_file():
            try:
                result = json.loads(js.read_text())
            except (OSError, ValueError):
                result = None
        if isinstance(result, dict) and isinstance(result.get("rows"), list):
            out.append((title, eval_table_html(result)))
        elif md.is_file():
            text = md.read_text()
            tables = markdown_tables(text)
            rest = "\n".join(ln for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("|"))
            body = "".join(html_table(h, r, cls="eval", markdown=True) for h, r in tables)
            out.append((title, body + (f'<p class="note">{_inline_md(rest)}</p>' if rest else "")))
    return out


def _rel(p: Path, root: Path | None) -> str:
    if root is not None:
        try:
            rel = p.resolve().relative_to(root.resolve()).as_posix()
            return rel if rel != "." else p.name
        except ValueError:
            pass
    return str(p)


# ------------------------------------------------------------------ media
@dataclass
class Media:
    path: Path
    caption: str
    group: str

    @property
    def mime(self) -> str | None:
        ext = self.path.suffix.lower()
        return VIDEO_TYPES.get(ext) or IMAGE_TYPES.get(ext)

    @property
    def is_video(self) -> bool:
        return self.path.suffix.lower() in VIDEO_TYPES


def _captions(folder: Path) -> dict[str, str]:
    f = folder / CAPTIONS_FILE
    if f.is_file():
        try:
            data = json.loads(f.read_text())
            return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}
        except (OSError, ValueError):
            return {}
    return {}


def collect_media(paths: Sequence[Path], root: Path | None, images: bool = True) -> list[Media]:
    """Videos and GIFs (and, with ``images``, pictures) of the given files and folders (searched
    recursively), grouped by folder; a folder's ``captions.json`` gives their captions."""
    kinds = set(VIDEO_TYPES) | {".gif"} | (set(IMAGE_TYPES) if images else set())
    found: list[Path] = []
    for p in paths:
        if p.is_file():
            if p.suffix.lower() in kinds:
                found.append(p)
        elif p.is_dir():
            found += sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in kinds
                            and not f.name.startswith("."))
    out, seen = [], set()
    for f in found:
        f = f.resolve()
        if f in seen:
            continue
        seen.add(f)
        cap = _captions(f.parent).get(f.name, f.stem)
        out.append(Media(path=f, caption=cap, group=_rel(f.parent, root)))
    return out


def _limit_media(media: list[Media], max_items: int) -> tuple[list[Media], int]:
    """At most ``max_items``, keeping the last groups (the latest epochs) whole where possible."""
    if max_items <= 0 or len(media) <= max_items:
        return media, 0
    groups: dict[str, list[Media]] = {}
    for m in media:
        groups.setdefault(m.group, []).append(m)
    kept: list[list[Media]] = []
    n = 0
    for g in reversed(list(groups)):
        if n >= max_items:
            break
        take = groups[g][: max_items - n]
        kept.insert(0, take)
        n += len(take)
    flat = [m for grp in kept for m in grp]
    return flat, len(media) - len(flat)


def media_html(media: list[Media]) -> str:
    groups: dict[str, list[Media]] = {}
    for m in media:
        groups.setdefault(m.group, []).append(m)
    out = []
    for g in sorted(groups, reverse=True):  # latest epoch first
        figs = []
        for m in groups[g]:
            src = data_uri(m.path.read_bytes(), m.mime or "application/octet-stream")
            if m.is_video:
                el = (f'<video class="clip" controls preload="auto" playsinline src="{src}" '
                      f'title="{_e(m.path.name)}"></video>')
            else:
                kind = "clip" if m.path.suffix.lower() == ".gif" else "picture"
                el = f'<img class="{kind}" alt="{_e(m.path.name)}" src="{src}">'
            figs.append(f"<figure>{el}<figcaption>{_e(m.caption)}</figcaption></figure>")
        label = g if not Path(g).is_absolute() else Path(g).name  # a folder outside the run: its name
        out.append(f'<h3 title="{_e(g)}">{_e(label)}</h3><div class="media">{"".join(figs)}</div>')
    return "".join(out)


# ------------------------------------------------------------------ run, eval and sweep pages
def _config_html(d: Path) -> str:
    parts = []
    cfg = d / "config.yaml"
    if cfg.is_file():
        parts.append(_details("config.yaml (resolved)", f"<pre>{_e(cfg.read_text())}</pre>"))
    info = d / "run.json"
    if info.is_file():
        try:
            data = json.loads(info.read_text())
        except (OSError, ValueError):
            data = None
        if isinstance(data, dict):
            parts.append(html_table(["key", "value"], [[k, json.dumps(v) if not isinstance(v, str) else v]
                                                       for k, v in data.items()], cls="kv"))
    return "".join(parts)


def _run_eval_dirs(d: Path) -> list[Path]:
    dirs = []
    for c in (d, d / "eval"):
        if (c / "eval.json").is_file() or (c / "eval.md").is_file():
            dirs.append(c)
    return dirs


@dataclass
class Page:
    title: str
    subtitle: str
    sections: list[str] = field(default_factory=list)
    toc: list[tuple[str, str]] = field(default_factory=list)

    def add(self, title: str, body: str, anchor: str) -> None:
        self.sections.append(_section(title, body, anchor))
        self.toc.append((anchor, title))


def _run_sections(page: Page, d: Path, evals: Sequence[Path]) -> None:
    cfg = _config_html(d)
    if cfg:
        page.add("Run", cfg, "run")
    if (d / "metrics.csv").is_file():
        plots = curve_plots(d / "metrics.csv")
        page.add("Curves", _images_grid(plots) if plots else "<p>metrics.csv holds no numbers yet.</p>", "curves")
    ev = eval_sections([*_run_eval_dirs(d), *evals], d)
    if ev:
        page.add("Evaluation", "".join(f"<h3>{_e(t)}</h3>{b}" for t, b in ev), "evaluation")


def _sweep_sections(page: Page, d: Path, evals: Sequence[Path]) -> None:
    rep = make_report(d)
    n_ok = sum(e.ok for e in rep.entries)
    what = rep.caption or "Each cell is mean ± 95% CI of the model's row; the best value of each metric is in bold."
    body = [f"<p>{n_ok} of {len(rep.entries)} runs have results. {_e(what)}</p>"]
    tables = markdown_tables(rep.markdown) if n_ok else []
    body += [html_table(h, r, cls="sweep", markdown=True) for h, r in tables]
    if not tables:
        body.append("<p>No run has results yet.</p>")
    missing = [e for e in rep.entries if not e.ok]
    if missing:
        items = []
        for e in missing:
            setting = " ".join(f"{k}={format_value(e.params[k])}" for k in rep.settings if k in e.params)
            items.append(f"<li><code>{_e(e.id)}</code> {_e(e.state)}{': ' + _e(e.error) if e.error else ''}"
                         f" {_e(setting)}</li>")
        body.append("<h3>Missing or failed runs</h3><ul>" + "".join(items) + "</ul>")
    page.add(f"Sweep {rep.name}", "".join(body), "sweep")
    if rep.plots:
        page.add("Sweep plots", _images_grid([(p.stem, p.read_bytes()) for p in rep.plots], cls="plots wide"),
                 "sweep-plots")
    val = _sweep_val_loss(d, [e.id for e in rep.entries])
    if val:
        page.add("Validation loss of every run", _images_grid([val], cls="plots wide"), "sweep-curves")
    cfgs = [(e.id, d / e.id / "config.yaml") for e in rep.entries if (d / e.id / "config.yaml").is_file()]
    if cfgs:
        page.add("Run configs", "".join(_details(i, f"<pre>{_e(p.read_text())}</pre>") for i, p in cfgs), "configs")
    ev = eval_sections(list(evals), d)
    if ev:
        page.add("Evaluation", "".join(f"<h3>{_e(t)}</h3>{b}" for t, b in ev), "evaluation")


def _sweep_val_loss(d: Path, ids: Sequence[str], key: str = "val/loss") -> tuple[str, bytes] | None:
    series = []
    for rid in ids:
        f = d / rid / "metrics.csv"
        if not f.is_file():
            continue
        pts = [(e, v) for e, _, v in read_metrics_csv(f).get(key, []) if e is not None]
        if pts:
            series.append((rid, pts))
    if not series:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    for rid, pts in series:
        ax.plot([e for e, _ in pts], [v for _, v in pts], "o-" if len(pts) <= 30 else "-", markersize=3,
                linewidth=1.2, label=rid)
    ax.set_xlabel("epoch", fontsize=8)
    ax.set_ylabel(key, fontsize=8)
    ax.grid(alpha=0.3)
    if len(series) <= 12:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    png = _png(fig)
    plt.close(fig)
    return (key, png)


# ------------------------------------------------------------------ the page
_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1d2330;background:#f6f7f9}
header{background:#1f2a44;color:#fff;padding:18px 28px}
header h1{margin:0 0 4px;font-size:22px}header p{margin:0;opacity:.8;font-size:13px}
nav{padding:8px 28px;background:#e8ebf1;font-size:13px}nav a{margin-right:14px;color:#1f2a44}
main{padding:8px 28px 40px}section{background:#fff;border-radius:8px;padding:6px 18px 16px;margin:16px 0;
box-shadow:0 1px 3px rgba(0,0,0,.08)}h2{font-size:18px;border-bottom:1px solid #e2e5ea;padding-bottom:6px}
h3{font-size:15px;margin:14px 0 6px}.scroll{overflow-x:auto}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0}th,td{border:1px solid #d6dae1;padding:4px 8px;
text-align:right;white-space:nowrap}th{background:#eef1f5}td:first-child,th:first-child{text-align:left}
tbody tr:nth-child(even){background:#fafbfc}table.kv td{text-align:left;white-space:normal}
pre{background:#f3f4f6;padding:10px;font-size:12px;overflow:auto;max-height:520px}
details{margin:8px 0}summary{cursor:pointer;font-weight:600}
.plots,.media{display:flex;flex-wrap:wrap;gap:12px}figure{margin:0;background:#fff}
.plots img{width:370px;border:1px solid #e2e5ea}.plots.wide img{width:auto;max-width:100%}
.media video,.media img.clip{width:560px;max-width:100%;background:#000;border-radius:4px}
.media img.picture{max-width:100%;border:1px solid #e2e5ea}
figcaption{font-size:12px;color:#555;max-width:560px;margin-top:3px}.note{font-size:12px;color:#555}
"""

_SCRIPT = """
(function(){
  var vids=document.querySelectorAll('video'), body=document.body, selftest=location.hash==='#selftest';
  var ready=0, failed=0, played=0;
  body.dataset.videosTotal=vids.length; body.dataset.videosReady=0; body.dataset.videosFailed=0;
  body.dataset.videosPlayed=0;
  vids.forEach(function(v){
    var ok=false, moved=false;
    function onReady(){ if(ok) return; ok=true; ready++; body.dataset.videosReady=ready;
      if(selftest){ v.muted=true; var p=v.play(); if(p&&p.catch) p.catch(function(){}); } }
    v.addEventListener('loadeddata', onReady);
    v.addEventListener('error', function(){ failed++; body.dataset.videosFailed=failed; });
    v.addEventListener('timeupdate', function(){ if(!moved&&v.currentTime>0){ moved=true; played++;
      body.dataset.videosPlayed=played; } });
    if(v.readyState>=2) onReady();
  });
})();
"""


def render_page(page: Page) -> str:
    nav = "".join(f'<a href="#{_e(a)}">{_e(t)}</a>' for a, t in page.toc)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(page.title)}</title><style>{_CSS}</style></head><body>"
        f"<header><h1>{_e(page.title)}</h1><p>{_e(page.subtitle)}</p></header><nav>{nav}</nav>"
        f"<main>{''.join(page.sections)}</main><script>{_SCRIPT}</script></body></html>\n"
    )


def build_report(path: str | Path, out: str | Path | None = None, *, media: Sequence[str | Path] = (),
                 evals: Sequence[str | Path] = (), title: str | None = None, max_media: int = 24) -> Path:
    """Write the report of a run, sweep or eval folder to ``out`` (default ``DIR/report.html``),
    atomically; returns its path."""
    d = Path(path).resolve()
    kind = folder_kind(d)
    extra_media = [Path(m) for m in media]
    for m in extra_media:
        if not m.exists():
            raise ReportError(f"--media {m}: no such file or folder")
    eval_dirs = []
    for e in evals:
        p = Path(e)
        p = p.parent if p.is_file() else p
        if not ((p / "eval.json").is_file() or (p / "eval.md").is_file()):
            raise ReportError(f"--eval {e}: no eval.json or eval.md there")
        eval_dirs.append(p)
    stamp = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    page = Page(title=title or f"mospa {kind}: {d.name}", subtitle=f"{d} · report written {stamp}")
    if kind == "run":
        _run_sections(page, d, eval_dirs)
    elif kind == "sweep":
        _sweep_sections(page, d, eval_dirs)
    else:
        cfg = _config_html(d)
        if cfg:
            page.add("Config", cfg, "run")
        ev = eval_sections([d, *eval_dirs], d)
        page.add("Evaluation", "".join(f"<h3>{_e(t)}</h3>{b}" for t, b in ev), "evaluation")
    sources = ([d / "media"] if (d / "media").is_dir() else [])
    items = collect_media(sources, d, images=False) + collect_media(extra_media, d, images=True)
    items, dropped = _limit_media(items, max_media)
    if items:
        note = (f"<p class=\"note\">{dropped} older clip(s) left out (at most {max_media}).</p>" if dropped else "")
        page.add("Clips", note + media_html(items), "clips")
    out_path = Path(out) if out else d / "report.html"
    write_text_atomic(out_path, render_page(page))
    _readable(out_path)
    return out_path


def _readable(path: Path) -> None:
    """The temporary file behind an atomic write is private (0600); a report is for sharing."""
    mask = os.umask(0)
    os.umask(mask)
    try:
        os.chmod(path, 0o666 & ~mask)
    except OSError:  # pragma: no cover - a filesystem without modes
        pass


def report_command(path: str | Path, out: str | Path | None = None, media: Sequence[str] = (),
                   evals: Sequence[str] = (), title: str | None = None, max_media: int = 24) -> int:
    """``mospa report``: 0 when written; :class:`ReportError` (the CLI prints it) otherwise."""
    t = time.perf_counter()
    p = build_report(path, out, media=media, evals=evals, title=title, max_media=max_media)
    size = p.stat().st_size / 1e6
    print(f"wrote {p} ({size:.1f} MB, {time.perf_counter() - t:.1f} s)", file=sys.stdout)
    return 0


__all__ = ["ReportError", "build_report", "collect_media", "curve_panels", "eval_table_html", "folder_kind",
           "markdown_tables", "read_metrics_csv", "report_command"]
