"""Issue 21, item 3: the pages mospa writes show every name a user controls as text, never as markup.

- ``mospa report``: a run folder and a sweep folder whose folder names, config values, run.json,
  eval.json / eval.md names, metrics.csv columns, media file and folder names and captions carry
  HTML and JavaScript. The page shows each as written (the parser reads it back as text or as an
  attribute's value) and holds no element, attribute or script that came from them.
- ``mospa live``: the viser view shows only numbers (time, compute, real-time factor, the source
  position) in plain text fields and one fixed markdown line; the checkpoint, audio and output
  file names never reach the page. Markdown is rendered as HTML, so any user string put there
  would have to be escaped: the test runs the command on files whose paths carry markup and checks
  every markdown element holds none of it.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from mospa.media.report import build_report
from test_report import EVAL, parse, write_gif, write_metrics, write_mp4

# Tags the report itself writes; anything else in a parsed page came from a user's string.
REPORT_TAGS = {"html", "head", "meta", "title", "style", "body", "header", "h1", "p", "nav", "a", "main",
               "section", "h2", "h3", "details", "summary", "pre", "div", "table", "thead", "tbody", "tr", "th",
               "td", "b", "code", "figure", "img", "video", "figcaption", "ul", "li", "script"}
# A folder named '<script>alert(3)<' holding one named 'script>': every path below reads
# '.../<script>alert(3)</script>/...', a whole script element, though no file name holds a '/'.
SCRIPT_DIR = ("<script>alert(3)<", "script>")


def _payload_root(tmp_path: Path) -> Path:
    root = tmp_path.joinpath(*SCRIPT_DIR)
    root.mkdir(parents=True)
    assert "<script>alert(3)</script>" in str(root)
    return root


def _texts(page) -> list[str]:
    return [s for chunks in page.text.values() for s in chunks]


def assert_inert(html_text: str, page, payloads) -> None:
    """Nothing a user wrote became markup: only the report's own tags, no event attribute, every
    picture and video from a data: URI, one script (the report's own, with no alert in it), and
    no payload anywhere in the file's source as written (only escaped)."""
    tags = {t for t, _ in page.elements}
    assert tags <= REPORT_TAGS, tags - REPORT_TAGS
    for tag, attrs in page.elements:
        events = [k for k in attrs if k.lower().startswith("on")]
        assert not events, (tag, attrs)
        if tag in ("img", "video"):
            assert attrs.get("src", "").startswith("data:"), (tag, attrs)
    scripts = page.tags("script")
    assert len(scripts) == 1 and "src" not in scripts[0]
    assert not any("alert(" in s for s in page.text.get("script", []))
    for p in payloads:
        assert p not in html_text, f"{p!r} is in the page's source unescaped"


def assert_shown(page, payloads) -> None:
    """Each payload is in the page's text exactly as written (escaped in the source, read back)."""
    texts = _texts(page)
    for p in payloads:
        assert any(p in s for s in texts), f"{p!r} is not shown in the page's text"


# ---------------------------------------------------------------------- the report of a run
RUN_NAME = 'run "><img src=x onerror=alert(1)> & <svg onload=alert(2)>'
CONFIG = ('run:\n  name: "<script>alert(4)</script>"\nmodel:\n  name: <img src=x onerror=alert(5)>\n'
          "  note: a & b 'c' \"d\"\n  latent_dim: 32\n")
RUN_JSON = {"git_commit": "<script>alert(6)</script>", "<img src=x onerror=alert(7)>": "a key",
            "tags": ["<svg onload=alert(8)>", "&amp;"]}
CURVE = "<iframe onload=alert(9)>"  # a metrics.csv column val/<...>: the plot's title
EVAL_X = {
    "protocol": "<script>alert(10)</script> & co", "evaluator": "<img src=x onerror=alert(11)>",
    "checkpoint": {"path": "ckpt/<svg onload=alert(12)>.ckpt", "reason": "best & <i>val</i>"},
    "metric_order": ["FID <u>x</u>"],
    "rows": [{"method": '"><img src=x onerror=alert(13)>',
              "metrics": {"FID <u>x</u>": {"mean": 1.0, "ci": 0.1}, "<script>alert(14)</script>": {"mean": 2.0}}}],
}
EVAL_MD = ("| method | <u>FID</u> |\n|---|---|\n| <img src=x onerror=alert(15)> | 3.0 |\n\n"
           "note <script>alert(16)</script> & more\n")
EPOCH = 'epoch "><img src=x onerror=alert(18)>'
CLIP = "clip <svg onload=alert(19)>.mp4"
CAPTION = "<script>alert(20)</script> & caption"
CLIP2 = 'clip2 "><img src=x onerror=alert(21)>.mp4'  # no caption: its stem is shown
EXTRA = "extra <svg onload=alert(23)>"
GIF = 'anim "><img src=x onerror=alert(24)>.gif'
TITLE = "<script>alert(25)</script> & title"


def make_payload_run(tmp_path: Path) -> tuple[Path, Path, Path]:
    """(run folder, an outside eval folder, an outside media folder), every name a payload."""
    root = _payload_root(tmp_path)
    run = root / RUN_NAME
    run.mkdir()
    (run / "config.yaml").write_text(CONFIG)
    (run / "run.json").write_text(json.dumps(RUN_JSON))
    with open(run / "metrics.csv", "w") as fh:
        fh.write(f"epoch,step,val/loss,val/{CURVE}\n")
        for e in range(3):
            fh.write(f"{e},{e + 1},{2.0 - 0.3 * e},{1.0 + 0.1 * e}\n")
    (run / "eval.json").write_text(json.dumps(EVAL_X))
    (run / "eval").mkdir()
    (run / "eval" / "eval.md").write_text(EVAL_MD)
    clips = run / "media" / EPOCH
    write_mp4(clips / CLIP, frames=10)
    write_mp4(clips / CLIP2, frames=10)
    (clips / "captions.json").write_text(json.dumps({CLIP: CAPTION}))
    ev = root / 'ev "><img src=x onerror=alert(17)>'
    ev.mkdir()
    (ev / "eval.json").write_text(json.dumps(EVAL))
    extra = root / EXTRA
    extra.mkdir()
    write_gif(extra / GIF)
    return run, ev, extra


def test_run_report_shows_every_user_string_as_text(tmp_path):
    run, ev, extra = make_payload_run(tmp_path)
    out = build_report(run, media=[extra], evals=[ev])
    html_text = out.read_text()
    page = parse(html_text)

    # the header: the folder's name (title, h1) and its path (the subtitle)
    assert page.text["title"] == [f"mospa run: {RUN_NAME}"]
    assert f"mospa run: {RUN_NAME}" in page.text["h1"]
    assert any(str(run) in s for s in page.text["p"])
    # config.yaml as written, run.json's keys and values
    assert CONFIG in page.text["pre"]
    kv = next(t for t in page.tables if t and t[0] == ["key", "value"])
    assert kv[1:] == [["git_commit", "<script>alert(6)</script>"], ["<img src=x onerror=alert(7)>", "a key"],
                      ["tags", json.dumps(RUN_JSON["tags"])]]
    # the curve of a column named with markup: its plot's alt and title
    plots = [a for a in page.tags("img") if a.get("src", "").startswith("data:image/png")]
    assert sorted(a["alt"] for a in plots) == sorted(["loss", CURVE])
    assert all(a["title"] == a["alt"] for a in plots)
    # eval.json: method names, metric keys, the notes (protocol, evaluator, checkpoint path and reason)
    table = next(t for t in page.tables if t and t[0][:1] == ["method"] and len(t[0]) == 3)
    assert table == [["method", "FID <u>x</u>", "<script>alert(14)</script>"],
                     ['"><img src=x onerror=alert(13)>', "1.000 ± 0.100", "2.000"]]
    # eval.md (eval/ holds no eval.json): its cells and its text
    md = next(t for t in page.tables if t and t[0] == ["method", "<u>FID</u>"])
    assert md[1:] == [["<img src=x onerror=alert(15)>", "3.0"]]
    # the outside eval folder: its path as the heading
    assert str(ev) in page.text["h3"]
    assert_shown(page, ["<script>alert(10)</script> & co", "<img src=x onerror=alert(11)>",
                        "ckpt/<svg onload=alert(12)>.ckpt (best & <i>val</i>)",
                        "note <script>alert(16)</script> & more"])
    # media: the epoch folder (heading and its title), each file's name, the caption, a stem
    heads = [a.get("title") for t, a in page.elements if t == "h3" and a.get("title")]
    assert f"media/{EPOCH}" in heads and str(extra) in heads
    assert f"media/{EPOCH}" in page.text["h3"] and EXTRA in page.text["h3"]
    assert sorted(v["title"] for v in page.tags("video")) == sorted([CLIP, CLIP2])
    assert [a["alt"] for a in page.tags("img") if a.get("src", "").startswith("data:image/gif")] == [GIF]
    captions = page.text["figcaption"]
    assert CAPTION in captions and Path(CLIP2).stem in captions and Path(GIF).stem in captions

    assert_inert(html_text, page, [RUN_NAME, CONFIG.splitlines()[1].strip(), RUN_JSON["tags"][0], CURVE,
                                   EVAL_X["protocol"], EVAL_X["rows"][0]["method"], EPOCH, CLIP, CAPTION, CLIP2,
                                   EXTRA, GIF, "<script>alert(3)</script>"])

    # --title: the page's title and heading
    titled = build_report(run, tmp_path / "titled.html", title=TITLE, max_media=1)
    html_text = titled.read_text()
    page = parse(html_text)
    assert page.text["title"] == [TITLE] and TITLE in page.text["h1"]
    assert_inert(html_text, page, [TITLE, RUN_NAME, CAPTION])


# ---------------------------------------------------------------------- the report of a sweep
SWEEP_DIR = 'sweep "><img src=x onerror=alert(30)>'
SWEEP_NAME = "<script>alert(39)</script> & co"
METRIC = "FID <img src=x onerror=alert(38)>"
RUNS = [
    {"id": 'lr "><img src=x onerror=alert(31)>', "params": {"optim.lr": 0.001, "model.tag": "<svg onload=alert(32)>"}},
    {"id": "lr <iframe onload=alert(33)> & co",
     "params": {"optim.lr": 0.01, "model.tag": '"><img src=x onerror=alert(34)>'}},
    {"id": "missing <script>alert(35)</script>", "params": {"optim.lr": 0.1, "model.tag": "t"}},  # never run
    {"id": "failed <svg onload=alert(36)>", "params": {"optim.lr": 1.0, "model.tag": "u"}},
]
ERROR = "<script>alert(37)</script> & boom"


def make_payload_sweep(tmp_path: Path) -> Path:
    d = tmp_path / "sweeps" / SWEEP_DIR
    d.mkdir(parents=True)
    (d / "sweep.json").write_text(json.dumps({"name": SWEEP_NAME, "runs": RUNS}))
    for i, r in enumerate(RUNS[:2]):
        rd = d / r["id"]
        rd.mkdir()
        (rd / "status.json").write_text(json.dumps({"state": "done", "params": r["params"]}))
        (rd / "config.yaml").write_text(f"optim:\n  lr: {r['params']['optim.lr']}\nmodel:\n"
                                        f"  tag: '{r['params']['model.tag']}'\n")
        write_metrics(rd / "metrics.csv")
        (rd / "eval.json").write_text(json.dumps({"protocol": "<script>alert(40)</script>", "rows": [
            {"method": "model", "metrics": {METRIC: {"mean": 5.0 + i, "ci": 0.5}}}]}))
    failed = d / RUNS[3]["id"]
    failed.mkdir()
    (failed / "status.json").write_text(json.dumps({"state": "failed", "error": ERROR, "params": RUNS[3]["params"]}))
    return d


def test_sweep_report_shows_every_user_string_as_text(tmp_path):
    d = make_payload_sweep(tmp_path)
    html_text = build_report(d).read_text()
    page = parse(html_text)

    assert page.text["title"] == [f"mospa sweep: {SWEEP_DIR}"]
    assert any(str(d) in s for s in page.text["p"])
    # the sweep's name: its section's heading and the link to it
    assert f"Sweep {SWEEP_NAME}" in page.text["h2"] and f"Sweep {SWEEP_NAME}" in page.text["a"]
    # the table: run ids (folder names), the swept values, the metric's name
    table = next(t for t in page.tables if t and t[0][:1] == ["run"])
    assert table == [["run", "optim.lr", "model.tag", METRIC],
                     [RUNS[0]["id"], "0.001", RUNS[0]["params"]["model.tag"], "5.000 ± 0.500"],
                     [RUNS[1]["id"], "0.01", RUNS[1]["params"]["model.tag"], "6.000 ± 0.500"]]
    # the missing and the failed run: id, state, the error, the setting
    codes = page.text["code"]
    assert RUNS[2]["id"] in codes and RUNS[3]["id"] in codes
    assert_shown(page, [f"failed: {ERROR} optim.lr=1.0 model.tag=u", "missing optim.lr=0.1 model.tag=t"])
    # each run's config, under its id
    assert page.text["summary"] == [RUNS[0]["id"], RUNS[1]["id"]]
    assert any(RUNS[1]["params"]["model.tag"] in s for s in page.text["pre"])

    assert_inert(html_text, page, [SWEEP_DIR, SWEEP_NAME, METRIC, ERROR, *(r["id"] for r in RUNS),
                                   *(r["params"]["model.tag"] for r in RUNS[:2])])


# ---------------------------------------------------------------------- the live view
from test_live import ckpt, free_port, wav  # noqa: E402,F401  (the tiny checkpoint and clip fixtures)

# The payloads' tags, as a markdown element would hold them unescaped.
LIVE_MARKUP = ("<script", "<img", "<svg", "<iframe")


@pytest.fixture
def gui_calls(monkeypatch):
    """Every element any viser GUI adds, as (kind, handle), and every LiveView made."""
    viser = pytest.importorskip("viser")  # the optional extra mospa[live]: no view to test without it

    import mospa.generation.live.command as live  # where live_command finds LiveView

    calls: list[tuple[str, object]] = []

    def recording(name, orig):
        def add(self, *args, **kwargs):
            handle = orig(self, *args, **kwargs)
            calls.append((name, handle))
            return handle

        return add

    for name in dir(viser.GuiApi):
        if name.startswith("add_"):
            monkeypatch.setattr(viser.GuiApi, name, recording(name, getattr(viser.GuiApi, name)))
    views = []

    class Recorded(live.LiveView):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            views.append(self)

    monkeypatch.setattr(live, "LiveView", Recorded)
    return calls, views


def _strings(handle) -> dict[str, str]:
    """The strings an element shows: markdown's source, a field's label, value and hint."""
    out = {}
    for prop in ("content", "label", "value", "hint"):
        try:
            v = getattr(handle, prop)
        except (AttributeError, AssertionError):
            continue
        if isinstance(v, str):
            out[prop] = v
    return out


def test_live_view_puts_no_user_string_into_markup(ckpt, wav, tmp_path, gui_calls):
    from mospa.cli import main

    calls, views = gui_calls
    root = _payload_root(tmp_path) / '"><img src=x onerror=alert(2)> & <svg onload=alert(4)>'
    root.mkdir()
    bad_ckpt = root / "model <iframe onload=alert(5)>.ckpt"
    bad_wav = root / 'clip "><img src=x onerror=alert(6)>.wav'
    out = root / "out <svg onload=alert(7)>.npz"
    shutil.copy(ckpt, bad_ckpt)
    shutil.copy(wav, bad_wav)
    user = [str(bad_ckpt), str(bad_wav), str(out), bad_ckpt.name, bad_wav.name, out.name, root.name]
    assert main(["live", "--ckpt", str(bad_ckpt), "--stereo", str(bad_wav), "--source-world", "1.5,1.2,0.5",
                 "--genre", "sensitive", "--fast", "--hop", "15", "--steps", "2", "--port", str(free_port()),
                 "--linger", "0", "--out", str(out)]) == 0
    assert out.is_file()
    assert len(views) == 1
    view = views[0]
    assert calls, "the view added no GUI element (was the recording bypassed?)"

    shown = [(kind, _strings(h)) for kind, h in calls]
    # markdown (and HTML) elements are rendered as markup: a user's string there must be escaped
    # (today none is there at all)
    markup = [s for kind, s in shown if kind in ("add_markdown", "add_html")]
    assert markup, "the view's markdown line is gone"
    for s in markup:
        text = s.get("content", "")
        for m in LIVE_MARKUP:
            assert m not in text, f"markdown {text!r} holds {m!r}"
        for u in user:
            assert u not in text, f"markdown {text!r} holds the user's {u!r}"
    # every other element is a plain text field (shown as text, not HTML): where a string could go;
    # today they hold mospa's labels and numbers only
    assert {kind for kind, _ in shown} <= {"add_markdown", "add_text"}, sorted({k for k, _ in shown})
    assert re.fullmatch(r"\d+\.\d s", view.t_text.value), view.t_text.value
    assert re.fullmatch(r"\d+ ms", view.hop_text.value), view.hop_text.value
    assert re.fullmatch(r"-|\d+\.\d\dx", view.rtf_text.value), view.rtf_text.value
    assert view.src_text.value == "1.50,1.20,0.50"
    np.testing.assert_allclose(np.load(out)["source_world"][0], [1.5, 1.2, 0.5], atol=1e-6)
