"""``mospa report``: one self-contained HTML page of a run or sweep, checked in a real browser."""

from __future__ import annotations

import base64
import csv
import json
import math
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from mospa.cli import main
from mospa.media.report import ReportError, build_report, curve_panels, folder_kind, markdown_tables

CHROMIUM = shutil.which("chromium")


# ------------------------------------------------------------------ fixtures
def write_mp4(path: Path, frames: int = 45, size=(96, 64), fps: int = 30) -> Path:
    """A small H.264 clip straight from the bundled ffmpeg (a moving bright square)."""
    import imageio_ffmpeg

    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = size
    gen = imageio_ffmpeg.write_frames(str(path), (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                      macro_block_size=2, ffmpeg_log_level="error")
    gen.send(None)
    for t in range(frames):
        img = np.full((h, w, 3), 40, np.uint8)
        x = (t * 2) % (w - 16)
        img[20:36, x:x + 16] = (250, 200, 30)
        gen.send(img)
    gen.close()
    return path


def write_gif(path: Path) -> Path:
    from PIL import Image

    frames = [Image.fromarray(np.full((32, 48, 3), 30 * k, np.uint8)) for k in range(4)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=100, loop=0)
    return path


METRICS_HEADER = ["epoch", "step", "train/loss_step", "train/loss_epoch", "val/loss", "train/data", "val/data",
                  "lr-AdamW", "loss_weight/data"]


def write_metrics(path: Path, epochs: int = 4) -> list[dict]:
    """A metrics.csv shaped like Lightning's CSVLogger output: a step row per step, an epoch
    row per epoch (train), one per validation, a learning-rate row without an epoch."""
    rows = [{"step": 0, "lr-AdamW": 1e-3}]
    for e in range(epochs):
        rows.append({"epoch": e, "step": 2 * e + 1, "train/loss_step": 3.0 - 0.3 * e})
        rows.append({"epoch": e, "step": 2 * e + 1, "val/loss": 2.0 - 0.25 * e, "val/data": 1.0 - 0.1 * e})
        rows.append({"epoch": e, "step": 2 * e + 1, "train/loss_epoch": 2.5 - 0.2 * e, "train/data": 1.2 - 0.1 * e,
                     "loss_weight/data": 1.0})
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=METRICS_HEADER)
        w.writeheader()
        w.writerows(rows)
    return rows


EVAL = {
    "protocol": "mospa (test)", "repeats": 3, "clips": 4, "sampling": "ddpm, 2 steps, guidance 1.0",
    "evaluator": "none", "metric_order": ["R@1", "FID", "MPJPE"],
    "rows": [
        {"method": "Real motion", "metrics": {"R@1": {"mean": 0.5, "ci": 0.01}, "FID": {"mean": 0.0123, "ci": 0.004}}},
        {"method": "model", "metrics": {"R@1": {"mean": 0.25, "ci": float("nan")}, "FID": {"mean": 7.98149, "ci": 0.2},
                                        "MPJPE": {"mean": 1234.5678, "ci": 12.25}}},
    ],
}


def make_run(root: Path, media: bool = True) -> Path:
    run = root / "run"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text("model:\n  latent_dim: 32\n  name: mospa\ntrain:\n  media_every_n_epochs: 1\n")
    (run / "run.json").write_text(json.dumps({"git_commit": "abc1234", "dataset_fingerprint": "f00d"}))
    write_metrics(run / "metrics.csv")
    (run / "eval.json").write_text(json.dumps(EVAL))
    if media:
        for e in (0, 1):
            d = run / "media" / f"epoch_{e:04d}"
            write_mp4(d / "val_clip_0.mp4", frames=30 + 15 * e)
            (d / "captions.json").write_text(json.dumps({"val_clip_0.mp4": f"epoch {e} <clip & caption>"}))
    return run


class Page(HTMLParser):
    """Every element with its attributes, table cells per row, text per tag."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.elements: list[tuple[str, dict]] = []
        self.tables: list[list[list[str]]] = []
        self._cell: list[str] | None = None
        self._stack: list[str] = []
        self.text: dict[str, list[str]] = {}
        self.body: dict = {}

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.elements.append((tag, a))
        self._stack.append(tag)
        if tag == "body":
            self.body = a
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None
        if self._stack and self._stack[-1] == tag:
            self._stack.pop()

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._stack:
            self.text.setdefault(self._stack[-1], []).append(data)

    def tags(self, name: str) -> list[dict]:
        return [a for t, a in self.elements if t == name]


def parse(html_text: str) -> Page:
    p = Page()
    p.feed(html_text)
    return p


def expected_cell(m: dict | None) -> str:
    """The table's cell for an eval.json entry, written out independently: 3 decimals, 1 when
    the mean is 1000 or more (its CI too), the CI only when finite."""
    if m is None:
        return "–"
    digits = 1 if abs(m["mean"]) >= 1000 else 3
    return f"{m['mean']:.{digits}f}" + (f" ± {m['ci']:.{digits}f}" if math.isfinite(m["ci"]) else "")


def decode(uri: str) -> tuple[str, bytes]:
    head, data = uri.split(",", 1)
    assert head.startswith("data:") and head.endswith(";base64"), head[:40]
    return head[5:-7], base64.b64decode(data)


# ------------------------------------------------------------------ pure parts
def test_curve_panels_put_train_and_val_of_a_quantity_together():
    panels = curve_panels(["val/loss", "train/loss_step", "train/loss_epoch", "train/geo", "val/geo",
                           "lr-AdamW", "loss_weight/geo", "loss_weight/data", "val/recon_mpjpe_mm"])
    assert panels == {
        "loss": ["train/loss_epoch", "val/loss"],
        "loss (per step)": ["train/loss_step"],
        "geo": ["train/geo", "val/geo"],
        "recon_mpjpe_mm": ["val/recon_mpjpe_mm"],
        "learning rate": ["lr-AdamW"],
        "loss weights": ["loss_weight/data", "loss_weight/geo"],
    }


def test_markdown_tables_keep_escaped_bars_and_bold():
    text = ("# Sweep\n\nintro\n\n| run | lr | FID |\n|---|---|---|\n| a\\|b | 0.1 | **1.0 ± 0.1** |\n"
            "| c | 0.2 | 2.0 |\n\nafter\n")
    assert markdown_tables(text) == [(["run", "lr", "FID"], [["a|b", "0.1", "**1.0 ± 0.1**"], ["c", "0.2", "2.0"]])]


def test_folder_kind_and_a_clear_error_for_other_folders(tmp_path, capsys):
    run = make_run(tmp_path, media=False)
    assert folder_kind(run) == "run"
    (tmp_path / "ev").mkdir()
    (tmp_path / "ev" / "eval.json").write_text(json.dumps(EVAL))
    assert folder_kind(tmp_path / "ev") == "eval"
    other = tmp_path / "holiday photos"
    other.mkdir()
    (other / "a.txt").write_text("x")
    with pytest.raises(ReportError, match=re.escape(str(other)) + ".*neither a run folder"):
        build_report(other)
    assert main(["report", str(other)]) == 2
    err = capsys.readouterr().err
    assert str(other) in err and "neither a run folder" in err and "Traceback" not in err
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    # a folder holding a run folder and an eval folder (like the demo's) says where the run is
    demo = tmp_path / "demo"
    (demo / "train").mkdir(parents=True)
    write_metrics(demo / "train" / "metrics.csv")
    shutil.copytree(tmp_path / "ev", demo / "eval")
    with pytest.raises(ReportError, match=re.escape(str(demo)) + ".*run folders inside it: train"):
        build_report(demo)


# ------------------------------------------------------------------ the page
def test_run_report_is_one_self_contained_file(tmp_path):
    run = make_run(tmp_path)
    extra = write_mp4(tmp_path / "elsewhere" / "extra.mp4", frames=20)
    gif = write_gif(tmp_path / "elsewhere" / "anim.gif")
    out = tmp_path / "out" / "report.html"
    assert main(["report", str(run), "--out", str(out), "--media", str(tmp_path / "elsewhere")]) == 0
    assert out.is_file() and not [p for p in out.parent.iterdir() if p.name != "report.html"]  # atomic: no leftovers
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask  # as any new file, not mkstemp's private 0600
    text = out.read_text()
    page = parse(text)

    # nothing outside the file: every src is a data: URI, no stylesheet or script from elsewhere
    srcs = [a["src"] for t, a in page.elements if "src" in a]
    assert srcs and all(s.startswith("data:") for s in srcs)
    assert not page.tags("link") and not any("src" in a for a in page.tags("script"))
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)

    # the config, collapsible, and run.json
    assert "latent_dim: 32" in "".join(page.text.get("pre", []))
    assert page.tags("details") and "config.yaml" in "".join(page.text.get("summary", []))
    assert any(["git_commit", "abc1234"] in t for t in page.tables)

    # curves: one PNG per quantity (loss, loss per step, data, learning rate, loss weights)
    plots = [a for a in page.tags("img") if a["src"].startswith("data:image/png")]
    assert sorted(a["alt"] for a in plots) == sorted(["loss", "loss (per step)", "data", "learning rate",
                                                      "loss weights"])
    from PIL import Image
    import io

    for a in plots:
        mime, data = decode(a["src"])
        assert mime == "image/png" and Image.open(io.BytesIO(data)).size[0] > 200

    # the evaluation table, cell by cell against eval.json
    table = next(t for t in page.tables if t and t[0][:1] == ["method"])
    assert table[0] == ["method", "R@1", "FID", "MPJPE"]
    for row, ref in zip(table[1:], EVAL["rows"]):
        assert row == [ref["method"]] + [expected_cell(ref["metrics"].get(k)) for k in ("R@1", "FID", "MPJPE")]
    assert table[2] == ["model", "0.250", "7.981 ± 0.200", "1234.6 ± 12.2"]
    assert "mospa (test)" in text

    # clips: the two epochs' videos (latest first), the extra video and the GIF, bytes unchanged
    videos = page.tags("video")
    assert len(videos) == 3 and all("controls" in v for v in videos)
    got = [decode(v["src"]) for v in videos]
    assert [m for m, _ in got] == ["video/mp4"] * 3
    assert got[0][1] == (run / "media" / "epoch_0001" / "val_clip_0.mp4").read_bytes()
    assert got[1][1] == (run / "media" / "epoch_0000" / "val_clip_0.mp4").read_bytes()
    assert got[2][1] == extra.read_bytes()
    gifs = [decode(a["src"]) for a in page.tags("img") if a["src"].startswith("data:image/gif")]
    assert gifs == [("image/gif", gif.read_bytes())]
    captions = page.text.get("figcaption", [])
    assert "epoch 1 <clip & caption>" in captions and "epoch 0 <clip & caption>" in captions  # escaped, shown


def test_media_limit_keeps_the_latest_epochs(tmp_path):
    run = make_run(tmp_path)
    out = build_report(run, max_media=1)
    assert out == run / "report.html"
    page = parse(out.read_text())
    (video,) = page.tags("video")
    assert decode(video["src"])[1] == (run / "media" / "epoch_0001" / "val_clip_0.mp4").read_bytes()
    assert "1 older clip(s) left out" in out.read_text()


def _sweep(root: Path) -> Path:
    d = root / "lr_sweep"
    d.mkdir()
    runs = [{"id": f"lr-{lr}", "params": {"optim.lr": lr}} for lr in (0.001, 0.01, 0.1)]
    (d / "sweep.json").write_text(json.dumps({"name": "lr_sweep", "runs": runs}))
    for i, r in enumerate(runs[:2]):
        rd = d / r["id"]
        rd.mkdir()
        (rd / "status.json").write_text(json.dumps({"state": "done", "params": r["params"]}))
        (rd / "config.yaml").write_text(f"optim:\n  lr: {r['params']['optim.lr']}\n")
        write_metrics(rd / "metrics.csv")
        (rd / "eval.json").write_text(json.dumps({"protocol": "p", "rows": [
            {"method": "model", "metrics": {"FID": {"mean": 5.0 + i, "ci": 0.5}}}]}))
    return d


def test_sweep_report_has_the_table_plots_and_missing_runs(tmp_path):
    d = _sweep(tmp_path)
    assert folder_kind(d) == "sweep"
    page = parse(build_report(d).read_text())
    table = next(t for t in page.tables if t and t[0][:1] == ["run"])
    assert table[0] == ["run", "optim.lr", "FID"]
    assert table[1:] == [["lr-0.001", "0.001", "5.000 ± 0.500"], ["lr-0.01", "0.01", "6.000 ± 0.500"]]
    html_text = (d / "report.html").read_text()
    assert "<b>5.000 ± 0.500</b>" in html_text  # the best, in bold as in report.md
    assert (d / "report.md").is_file() and (d / "plots" / "FID.png").is_file()  # make_report's own outputs
    alts = [a.get("alt") for a in page.tags("img")]
    assert alts.count("FID") == 1 and alts.count("val/loss") == 1  # the sweep plot and every run's val/loss
    assert "lr-0.1" in "".join(page.text.get("code", []))  # the run without results is listed
    assert len(page.tags("details")) == 2  # each run's config


# ------------------------------------------------------------------ in a real browser
def _chromium(url: str, tmp: Path, *flags: str) -> subprocess.CompletedProcess:
    base = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-dev-shm-usage", "--mute-audio", f"--user-data-dir={tmp / 'profile'}"]
    env = {**os.environ, "HOME": str(tmp)}
    return subprocess.run([*base, *flags, url], capture_output=True, text=True, timeout=180, env=env)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (make test installs it where apt is)")
@pytest.mark.slow
def test_report_loads_and_plays_in_headless_chromium(tmp_path):
    """The page as Chromium sees it: the tables are there, every video decodes (the renderer's
    H.264 + AAC MP4 and a plain one) and plays, and the screenshot is a drawn page."""
    from mospa.media.render import render_clip

    run = make_run(tmp_path, media=False)
    t = np.arange(45) / 30.0
    joints = np.zeros((45, 25, 3))
    joints[:, :, 1] = np.linspace(0.0, 1.7, 25)[None]
    joints[:, :, 0] += 0.3 * np.sin(2 * np.pi * t)[:, None]
    sr = 16000
    tone = 0.3 * np.sin(2 * np.pi * 440 * np.arange(int(1.5 * sr)) / sr)
    rendered = render_clip(joints, run / "media" / "epoch_0000" / "val_clip_0.mp4", gt_joints=joints,
                           source_world=np.array([1.0, 1.2, 1.0]), audio=np.stack([tone, 0.5 * tone]),
                           sample_rate=sr, caption="browser check", size=(160, 120))
    assert rendered.suffix == ".mp4"
    write_mp4(run / "media" / "epoch_0001" / "val_clip_0.mp4")
    out = build_report(run, tmp_path / "site" / "report.html")

    dump = _chromium(out.resolve().as_uri() + "#selftest", tmp_path, "--dump-dom", "--virtual-time-budget=15000")
    assert dump.returncode == 0, dump.stderr[-2000:]
    dom = parse(dump.stdout)
    body = dom.body
    assert body.get("data-videos-total") == "2", body
    assert body.get("data-videos-failed") == "0", body
    assert body.get("data-videos-ready") == "2", body  # loadeddata: the first frame decoded
    assert int(body.get("data-videos-played", "0")) >= 1, body  # and the clock advanced when played
    table = next(t for t in dom.tables if t and t[0][:1] == ["method"])
    assert [r[0] for r in table[1:]] == ["Real motion", "model"]

    shot = tmp_path / "shot.png"
    res = _chromium(out.resolve().as_uri(), tmp_path, f"--screenshot={shot}", "--window-size=1280,2000",
                    "--hide-scrollbars")
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape == (2000, 1280, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 64 and img.std() > 20  # not a blank page
    assert np.abs(img[10, 10].astype(int) - (0x1F, 0x2A, 0x44)).max() <= 3  # the styled header is drawn
