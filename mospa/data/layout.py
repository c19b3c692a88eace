"""The SAM dataset layout as released, and its up-front validation.

::

    ROOT/
      audio/{id}_l.wav, audio/{id}_r.wav     one mono file per ear
      motion/{id}.npz                         betas (300,), poses (N,55,3) or (N,165), trans (N,3),
                                              sound_source (N,3) in the character's local frame
      splits/crossmodal_{train,val,test}.txt  one id a line
      audio.txt                               audio id -> class label
      ssl.npy, subject_ids.txt, ignore_list.txt

Ids: the first three digits are the audio id, the last digit the genre; which digit means which
genre is ``data.genre_map`` in config. Every problem found is reported with the file it is in
and what is wrong; :func:`check_dataset` collects all of them before failing.
"""

from __future__ import annotations

import hashlib
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from mospa.utils.progress import track

# The SAM genres, in label order (the genre index of a sequence id); mospa.config.schema re-exports them.
GENRES = ("dull", "neutral", "sensitive")
SPLITS = ("train", "val", "test")
MOTION_KEYS = ("poses", "trans")
# Motion and audio may differ by a little (the release cuts both to the shorter one); more than
# this is a broken pair.
MAX_LENGTH_MISMATCH_S = 0.5


class DatasetError(ValueError):
    """A problem with a dataset folder; the message names the file and the fix."""


@dataclass(frozen=True)
class SequenceFiles:
    id: str
    split: str
    left: Path
    right: Path
    motion: Path
    audio_id: str
    genre: int  # index into GENRES


@dataclass
class CheckReport:
    root: Path
    sequences: dict[str, list[SequenceFiles]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    labels: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def raise_if_bad(self, limit: int = 20) -> None:
        if self.problems:
            shown = "\n  ".join(self.problems[:limit])
            more = f"\n  ... and {len(self.problems) - limit} more" if len(self.problems) > limit else ""
            raise DatasetError(
                f"dataset {self.root} has {len(self.problems)} problem(s):\n  {shown}{more}\n"
                f"Run 'mospa data check {self.root}' for the full list."
            )


def split_file(root: Path, split: str) -> Path:
    return Path(root) / "splits" / f"crossmodal_{split}.txt"


def read_id_list(path: Path) -> list[str]:
    ids = []
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            ids.append(line.split()[0])
    return ids


def read_audio_labels(path: Path) -> dict[str, str]:
    """``audio.txt``: one 'audio_id label' a line (space, tab, comma or colon separated)."""
    labels: dict[str, str] = {}
    if not Path(path).is_file():
        return labels
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = re.split(r"[\s,:;]+", line, maxsplit=1)
        labels[parts[0]] = parts[1].strip() if len(parts) > 1 else ""
    return labels


def parse_id(seq_id: str, genre_map: Mapping[str, str]) -> tuple[str, int]:
    """``(audio_id, genre index)`` of a SAM id, per the digit-to-genre map in config."""
    if len(seq_id) < 4 or not seq_id[:3].isdigit() or not seq_id[-1].isdigit():
        raise DatasetError(
            f"id '{seq_id}' does not follow the SAM convention (first three digits the audio id, "
            f"last digit the genre)"
        )
    digit = seq_id[-1]
    if digit not in genre_map:
        raise DatasetError(
            f"id '{seq_id}': genre digit '{digit}' is not in data.genre_map {dict(genre_map)}; "
            f"add it, e.g. data.genre_map.{digit}=neutral"
        )
    name = genre_map[digit]
    if name not in GENRES:
        raise DatasetError(f"data.genre_map maps '{digit}' to '{name}'; genres are {', '.join(GENRES)}")
    return seq_id[:3], GENRES.index(name)


def sequence_files(root: Path, seq_id: str, split: str, genre_map: Mapping[str, str]) -> SequenceFiles:
    audio_id, genre = parse_id(seq_id, genre_map)
    root = Path(root)
    return SequenceFiles(
        id=seq_id,
        split=split,
        left=root / "audio" / f"{seq_id}_l.wav",
        right=root / "audio" / f"{seq_id}_r.wav",
        motion=root / "motion" / f"{seq_id}.npz",
        audio_id=audio_id,
        genre=genre,
    )


def index_dataset(
    root: str | Path,
    genre_map: Mapping[str, str],
    ignore_list: str | None = "ignore_list.txt",
    splits: Iterable[str] = SPLITS,
) -> dict[str, list[SequenceFiles]]:
    """The sequences of each split, from the split files (no file contents read)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(
            f"dataset folder {root} does not exist. Point data.root at a folder in the SAM layout, "
            f"or leave data.root unset to use the built-in synthetic data"
        )
    ignored: set[str] = set()
    if ignore_list and (root / ignore_list).is_file():
        ignored = set(read_id_list(root / ignore_list))
    out: dict[str, list[SequenceFiles]] = {}
    for split in splits:
        path = split_file(root, split)
        if not path.is_file():
            raise DatasetError(f"split file {path} is missing (expected one id a line)")
        out[split] = [sequence_files(root, i, split, genre_map) for i in read_id_list(path) if i not in ignored]
    return out


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an npz archive; an empty, truncated, damaged or non-npz file is reported as
    corrupt (never by numpy's pickle hint: a motion file holds plain arrays only)."""
    size = path.stat().st_size
    if size == 0:
        raise DatasetError(f"{path}: motion file is corrupt: it is empty (0 bytes); replace it with the dataset's copy")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":
        raise DatasetError(f"{path}: motion file is corrupt: not an npz archive ({size} bytes); "
                           f"replace it with the dataset's copy")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except ValueError as e:
        if "pickle" in str(e):  # an object array inside: not a SAM motion file
            raise DatasetError(f"{path}: motion file is corrupt: it holds Python objects, not plain arrays") from None
        raise DatasetError(f"{path}: motion file is corrupt ({e}); replace it with the dataset's copy") from None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as e:
        raise DatasetError(f"{path}: motion file is corrupt: truncated or damaged npz ({e or type(e).__name__}); "
                           f"replace it with the dataset's copy") from None


def load_motion(path: Path) -> dict[str, np.ndarray]:
    """Read ``motion/{id}.npz``: poses as (N, 55, 3), trans (N, 3), betas, sound_source."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: motion file is missing")
    data = _read_npz(path)
    missing = [k for k in MOTION_KEYS if k not in data]
    if missing:
        raise DatasetError(f"{path}: missing key(s) {', '.join(missing)}; has {', '.join(sorted(data))}")
    poses = data["poses"]
    if poses.ndim == 2 and poses.shape[1] % 3 == 0:
        poses = poses.reshape(poses.shape[0], -1, 3)
    if poses.ndim != 3 or poses.shape[2] != 3 or poses.shape[1] < 25:
        raise DatasetError(f"{path}: 'poses' has shape {data['poses'].shape}; expected (N, 55, 3) or (N, 165)")
    n = poses.shape[0]
    trans = data["trans"]
    if trans.shape != (n, 3):
        raise DatasetError(f"{path}: 'trans' has shape {trans.shape}; expected ({n}, 3) to match poses")
    out = {"poses": poses.astype(np.float32), "trans": trans.astype(np.float32)}
    if "sound_source" in data:
        ss = data["sound_source"]
        if ss.shape == (3,):
            ss = np.broadcast_to(ss, (n, 3))
        if ss.shape != (n, 3):
            raise DatasetError(f"{path}: 'sound_source' has shape {ss.shape}; expected ({n}, 3)")
        out["sound_source"] = ss.astype(np.float32)
    out["betas"] = np.asarray(data.get("betas", np.zeros(10)), dtype=np.float32).reshape(-1)
    for k, v in out.items():
        if not np.all(np.isfinite(v)):
            raise DatasetError(f"{path}: '{k}' contains NaN or infinite values")
    return out


def _check_ears(seq: SequenceFiles) -> tuple[list[str], float | None]:
    import soundfile as sf  # lazy: libsndfile loads only for the deep check of the ears

    from mospa.data.audio import wav_truncation  # lazy: mospa.data.audio imports librosa (slow); layout stays light

    problems: list[str] = []
    infos = []
    for ear, path in (("left", seq.left), ("right", seq.right)):
        if not path.is_file():
            problems.append(f"{path}: {ear}-ear audio file is missing")
            continue
        try:
            info = sf.info(str(path))
        except Exception as e:
            problems.append(f"{path}: cannot read audio ({e})")
            continue
        if info.channels != 1:
            problems.append(f"{path}: has {info.channels} channels; each ear file must be mono")
        if info.frames == 0:
            problems.append(f"{path}: is empty (0 samples)")
        cut = wav_truncation(path)
        if cut:
            problems.append(f"{path}: {cut}")
        infos.append((path, info))
    if len(infos) == 2:
        (pl, il), (pr, ir) = infos
        if il.samplerate != ir.samplerate:
            problems.append(
                f"{pr}: sample rate {ir.samplerate} Hz differs from the left ear's {il.samplerate} Hz ({pl.name})"
            )
        elif abs(il.frames - ir.frames) > 0.01 * il.samplerate:
            problems.append(
                f"{pr}: {ir.frames} samples vs {il.frames} in the left ear: the ears differ by more than 10 ms"
            )
    if problems or len(infos) < 2:
        return problems, None
    for path, _ in infos:
        y, _sr = sf.read(str(path), dtype="float32", always_2d=False)
        if not np.all(np.isfinite(y)):
            problems.append(f"{path}: contains NaN or infinite samples")
    return problems, min(i.frames / i.samplerate for _, i in infos)


def check_sequence(seq: SequenceFiles, src_fps: int = 120) -> tuple[list[str], float | None]:
    """All problems of one sequence, and its audio length in seconds."""
    problems, seconds = _check_ears(seq)
    try:
        motion = load_motion(seq.motion)
    except DatasetError as e:
        problems.append(str(e))
        return problems, seconds
    if "sound_source" not in motion:
        problems.append(f"{seq.motion}: no 'sound_source' key (per-frame source position in the local frame)")
    if seconds is not None:
        motion_s = motion["poses"].shape[0] / src_fps
        if abs(motion_s - seconds) > MAX_LENGTH_MISMATCH_S:
            problems.append(
                f"{seq.motion}: motion lasts {motion_s:.2f} s at {src_fps} fps but its audio lasts "
                f"{seconds:.2f} s (more than {MAX_LENGTH_MISMATCH_S} s apart; wrong data.src_fps or a broken pair?)"
            )
    return problems, seconds


def check_dataset(root: str | Path, data_cfg, deep: bool = True, progress: bool = False) -> CheckReport:
    """Validate the whole folder; collect every problem rather than stop at the first."""
    root = Path(root)
    report = CheckReport(root=root)
    try:
        report.sequences = index_dataset(root, data_cfg.genre_map, data_cfg.ignore_list)
    except DatasetError as e:
        report.problems.append(str(e))
        return report
    report.labels = read_audio_labels(root / "audio.txt")
    seen: dict[str, str] = {}
    todo = [s for split in SPLITS for s in report.sequences.get(split, [])]
    for s in todo:
        if s.id in seen:
            report.problems.append(f"{split_file(root, s.split)}: id {s.id} is also in {split_file(root, seen[s.id]).name}")
        seen[s.id] = s.split
    if not deep:
        for s in todo:
            for path in (s.left, s.right, s.motion):
                if not path.is_file():
                    report.problems.append(f"{path}: missing (id {s.id} in {split_file(root, s.split).name})")
        return report
    iterator: Iterable[SequenceFiles] = todo
    if progress:
        iterator = track(todo, description="checking")
    for s in iterator:
        probs, secs = check_sequence(s, data_cfg.src_fps)
        report.problems.extend(probs)
        if secs is not None:
            report.seconds[s.id] = secs
    return report


def fingerprint(sequences: Mapping[str, list[SequenceFiles]]) -> str:
    """A short hash of the dataset: split membership and each file's size."""
    h = hashlib.sha1()
    for split in sorted(sequences):
        for s in sequences[split]:
            h.update(f"{split}/{s.id}/{s.genre}".encode())
            for p in (s.left, s.right, s.motion):
                h.update(str(p.stat().st_size if p.exists() else -1).encode())
    return h.hexdigest()[:16]


def check_command(cfg) -> int:
    """``mospa data check ROOT``: validate, print a summary table, exit non-zero on problems."""
    from rich.console import Console  # lazy: rich's console and table load only for this command
    from rich.table import Table  # lazy: as Console

    from mospa.data.audio import feature_dims  # lazy: mospa.data.audio imports librosa (slow); layout stays light

    console = Console()
    report = check_dataset(cfg.data.root, cfg.data, deep=True, progress=True)
    table = Table(title=f"SAM dataset {report.root}")
    table.add_column("split")
    for g in GENRES:
        table.add_column(g, justify="right")
    table.add_column("sequences", justify="right")
    table.add_column("audio (s)", justify="right")
    for split in SPLITS:
        seqs = report.sequences.get(split, [])
        counts = [sum(1 for s in seqs if s.genre == i) for i in range(len(GENRES))]
        secs = sum(report.seconds.get(s.id, 0.0) for s in seqs)
        table.add_row(split, *map(str, counts), str(len(seqs)), f"{secs:.1f}")
    console.print(table)
    dims = feature_dims(list(cfg.data.feature_parts))
    console.print(
        f"feature dims: {dims} per frame ({dims // 2} per ear; parts: {', '.join(cfg.data.feature_parts)}); "
        f"audio classes in audio.txt: {len(report.labels)}"
    )
    if report.problems:
        console.print(f"[red]{len(report.problems)} problem(s):[/red]")
        for p in report.problems:
            console.print(f"  {p}", markup=False, highlight=False, soft_wrap=True)
        return 1
    console.print("[green]OK[/green]")
    return 0
