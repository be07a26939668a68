"""Reading Apollo 3D Lane Synthetic files: JSON lines (the one reader, which the metric uses too)
and Apollo-layout directories (the real dataset or an export of this package)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .. import geometry
from ..truth import Frame


#: the largest annotation or prediction file read (whole, into memory): Apollo's test sets' files are
#: tens of MB; a file far beyond that is not one, and reading it would take the machine's memory
MAX_RECORDS_BYTES = 2 << 30


def read_records(json_path: Path, required: tuple[str, ...] = ("raw_file", "laneLines"),
                 kind: str = "annotation") -> list[dict]:
    """JSON lines of objects (Apollo format); a clear error naming the file and line for a missing
    file, a binary file, a malformed line, a line that is not an object or lacks a ``required``
    field. The one reader of such files, for the dataset and the metric alike."""
    json_path = Path(json_path)
    if json_path.exists() and not json_path.is_file():
        raise ValueError(f"{json_path}: not a regular file (a directory, device, FIFO or socket), expected an "
                         f"{kind} file of JSON lines")
    if not json_path.is_file():
        raise FileNotFoundError(f"no such {kind} file: {json_path}")
    size = json_path.stat().st_size
    if size > MAX_RECORDS_BYTES:
        raise ValueError(f"{json_path}: {size} bytes, more than the {MAX_RECORDS_BYTES} bytes an {kind} file of "
                         f"JSON lines may have here (it is read whole); split it")
    try:
        text = json_path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{json_path}: not a text file (expected JSON lines)") from None
    records = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{json_path}:{n}: not valid JSON ({e.msg})") from None
        if not isinstance(rec, dict):
            raise ValueError(f"{json_path}:{n}: expected a JSON object, got {type(rec).__name__}")
        for key in required:
            if key not in rec:
                raise ValueError(f"{json_path}:{n}: missing field {key!r}")
        records.append(rec)
    return records


class ApolloDataset:
    """Frames of an Apollo-layout directory (``ROOT/data_splits/<split>/<part>.json`` with
    ``raw_file`` relative to ROOT): the real 1080x1920 dataset or an export of this module.
    Images are resized to ``size``; intrinsics are always Apollo's scaled to ``size``."""

    def __init__(self, root: Path, split: str, part: str = "test", size=geometry.DEFAULT_SIZE):
        self.root = Path(root)
        self.size = size
        json_path = self.root / "data_splits" / split / f"{part}.json"
        self.records = read_records(json_path)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> Frame:
        rec = self.records[i]
        path = self.root / rec["raw_file"]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"cannot read image {path} (record {i})")
        if img.shape[:2] != tuple(self.size):
            img = cv2.resize(img, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
        lanes = [np.asarray(l, float).reshape(-1, 3) for l in rec["laneLines"]]
        vis = [np.asarray(v, float) for v in rec.get("laneLines_visibility", [np.ones(len(l)) for l in lanes])]
        cl = [np.asarray(l, float).reshape(-1, 3) for l in rec.get("centerLines", [])]
        cv = [np.asarray(v, float) for v in rec.get("centerLines_visibility", [np.ones(len(l)) for l in cl])]
        return Frame(img, float(rec.get("cam_height", geometry.MOUNT_HEIGHT_M)), float(rec.get("cam_pitch", 0.0)),
                     lanes, vis, cl, cv, rec["raw_file"])
