"""Readers of the URSO and SPEED/SPEED+ dataset layouts, both into the internal convention.

A reader returns a :class:`DatasetIndex`: the camera, every labelled sample in file order, and the
splits the folder defines. It checks the files fully (names, numbers, unit quaternions, depths,
split consistency, that every image exists) and raises :class:`DatasetFormatError` naming the file,
the line (1-based, the header is line 1) or JSON entry, and what was expected. It never drops or
reorders samples. Images are decoded later, by :mod:`pepso_lightning.data.dataset`.
"""

from __future__ import annotations

import csv
import difflib
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import conventions as cv

SPLITS = ("train", "val", "test")
POSE_COLUMNS = ("x", "y", "z", "q1", "q2", "q3", "q4")
# The ICRA paper names the scalar q0 and lists it last: x,y,z,q1,q2,q3,q0.
POSE_COLUMNS_Q0 = ("x", "y", "z", "q1", "q2", "q3", "q0")
SPEED_SPLIT_FILES = {"train": ("train.json",), "val": ("val.json", "validation.json"), "test": ("test.json",)}


class DatasetFormatError(ValueError):
    """A dataset file does not hold what its format requires (the message says where and what)."""


@dataclass(frozen=True, eq=False)  # eq=False: identity equality (fields hold numpy arrays)
class PoseSample:
    """One labelled image, pose in the internal convention (see :mod:`.conventions`)."""

    sample_id: str
    image_path: Path
    position: np.ndarray  # float64 [3], metres, camera frame
    quaternion: np.ndarray  # float64 [4], scalar last, w >= 0, body -> camera
    origin: str  # where the label came from, for error messages: "gt.csv line 5"


@dataclass(frozen=True)
class DatasetIndex:
    """What a reader found in a dataset folder."""

    root: Path
    format: str  # "urso" or "speed"
    camera_matrix: np.ndarray  # float64 [3, 3], for images of image_size
    image_size: tuple[int, int]  # (width, height) of the image files, as the camera describes
    samples: list[PoseSample]  # all labelled samples, file order
    splits: dict[str, list[PoseSample]] = field(default_factory=dict)  # from split files, if any
    metadata: dict[str, Any] = field(default_factory=dict)  # dataset.json, if any

    def __len__(self) -> int:
        return len(self.samples)


# --- shared checks -----------------------------------------------------------------------------

def _where(path: Path, line: int | None = None) -> str:
    return f"{path}" if line is None else f"{path} line {line}"


def _number(text: Any, path: Path, where: str, name: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise DatasetFormatError(f"{where}: {name} = {text!r} is not a number; expected a finite real number") from None
    if not math.isfinite(value):
        raise DatasetFormatError(f"{where}: {name} = {text!r}; expected a finite real number (no NaN or infinity)")
    return value


def _check_pose(t: np.ndarray, q: np.ndarray, where: str, depth_name: str) -> np.ndarray:
    """Validate a file pose; returns the renormalised quaternion (still in the file's order)."""
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        raise DatasetFormatError(f"{where}: the quaternion is zero; expected a unit quaternion")
    if abs(norm - 1.0) > cv.UNIT_NORM_TOLERANCE:
        raise DatasetFormatError(
            f"{where}: the quaternion has norm {norm:.6g}; expected a unit quaternion "
            f"(|norm - 1| <= {cv.UNIT_NORM_TOLERANCE:g}; closer ones are renormalised)"
        )
    if not t[2] > 0:
        raise DatasetFormatError(f"{where}: {depth_name} = {t[2]:g}; expected a depth > 0 (object in front of the camera)")
    return q / norm


def _load_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetFormatError(f"{path}: cannot read {what} ({err})") from None


def _read_camera_json(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """camera.json: ours {width,height,fx,fy,cx,cy}, or SPEED's {Nu,Nv,cameraMatrix} or {Nu,Nv,fx,fy,ppx,ppy}."""
    data = _load_json(path, "camera JSON")
    if not isinstance(data, dict):
        raise DatasetFormatError(f"{path}: expected a JSON object with the camera intrinsics")
    where = str(path)

    def num(key: str) -> float:
        if key not in data:
            raise DatasetFormatError(f"{path}: missing key {key!r}; found keys {sorted(data)}")
        return _number(data[key], path, where, key)

    if "width" in data or "height" in data:
        width, height = int(num("width")), int(num("height"))
        k = cv.camera_matrix(num("fx"), abs(num("fy")), num("cx"), num("cy"))
    elif "Nu" in data:
        width, height = int(num("Nu")), int(num("Nv"))
        if "cameraMatrix" in data:
            k = np.array(data["cameraMatrix"], dtype=np.float64)
            if k.shape != (3, 3) or not np.isfinite(k).all():
                raise DatasetFormatError(f"{path}: cameraMatrix must be a finite 3x3 list of lists")
        else:  # SPEED v1: focal length in metres and the pixel pitch
            fx, fy = num("fx") / num("ppx"), num("fy") / num("ppy")
            k = cv.camera_matrix(fx, fy, width / 2.0, height / 2.0)
    else:
        raise DatasetFormatError(
            f"{path}: expected keys width,height,fx,fy,cx,cy (or SPEED's Nu,Nv,cameraMatrix); found {sorted(data)}"
        )
    # A negative fy is the URSONet reference's y-up sign; the reader's y flip already accounts for it.
    k[1, 1] = abs(k[1, 1])
    if k[0, 0] <= 0 or width <= 0 or height <= 0:
        raise DatasetFormatError(f"{path}: expected positive width, height and fx; got {width}, {height}, {k[0, 0]}")
    return k, (width, height)


def _read_metadata(root: Path) -> dict[str, Any]:
    path = root / "dataset.json"
    if not path.is_file():
        return {}
    data = _load_json(path, "dataset metadata")
    return data if isinstance(data, dict) else {}


# --- URSO --------------------------------------------------------------------------------------

def _pose_columns(header: list[str], path: Path) -> tuple[str, ...]:
    names = [h.strip() for h in header]
    for wanted in (POSE_COLUMNS, POSE_COLUMNS_Q0):
        if all(c in names for c in wanted):
            return wanted
    missing = [c for c in POSE_COLUMNS if c not in names]
    hints = []
    for c in missing:
        close = difflib.get_close_matches(c, names, n=1, cutoff=0.5)
        if close:
            hints.append(f"{close[0]!r} for {c!r}?")
    hint = f" (did you mean {', '.join(hints)})" if hints else ""
    raise DatasetFormatError(
        f"{_where(path, 1)}: missing column(s) {missing}{hint}; expected a header with "
        f"{','.join(POSE_COLUMNS)} (or q0 as the scalar), found {names}"
    )


def read_urso_poses(path: Path, y_up: bool = True) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Poses of an URSO CSV (gt.csv or a split's poses file): [(position, quaternion, line)], internal."""
    path = Path(path)
    try:
        handle = path.open(newline="")
    except FileNotFoundError:
        raise DatasetFormatError(f"{path}: file not found; expected an URSO pose CSV with header "
                                 f"{','.join(POSE_COLUMNS)}") from None
    out = []
    with handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise DatasetFormatError(f"{path}: the file is empty; expected a header {','.join(POSE_COLUMNS)} and rows")
        columns = _pose_columns(header, path)
        names = [h.strip() for h in header]
        index = [names.index(c) for c in columns]
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                raise DatasetFormatError(f"{_where(path, line)}: empty row; expected {len(names)} values")
            if len(row) != len(names):
                raise DatasetFormatError(
                    f"{_where(path, line)}: {len(row)} values; expected {len(names)} (one per header column)"
                )
            where = _where(path, line)
            values = [_number(row[i], path, where, c) for i, c in zip(index, columns)]
            t, q = np.array(values[:3]), np.array(values[3:])
            q = _check_pose(t, q, where, "z")
            t, q = cv.urso_to_internal(t, q, y_up=y_up)
            out.append((t, q, line))
    return out


def _read_image_list(path: Path) -> list[tuple[str, int]]:
    out = []
    with path.open(newline="") as handle:
        for line, row in enumerate(csv.reader(handle), start=1):
            name = row[0].strip() if row else ""
            if not name:
                raise DatasetFormatError(f"{_where(path, line)}: empty line; expected an image file name")
            out.append((name, line))
    return out


def read_urso(root: str | Path, y_up: bool = True) -> DatasetIndex:
    """Read an URSO-layout folder: ``gt.csv``, ``<id>_rgb.png``, optional split files and camera.json."""
    root = Path(root)
    gt = root / "gt.csv"
    if not gt.is_file():
        raise DatasetFormatError(f"{gt}: file not found; an URSO folder needs gt.csv (header {','.join(POSE_COLUMNS)})")
    samples = []
    for row, (t, q, line) in enumerate(read_urso_poses(gt, y_up)):
        image = root / f"{row}_rgb.png"
        if not image.is_file():
            raise DatasetFormatError(f"{_where(gt, line)}: image {image} not found; expected <row>_rgb.png for each row")
        samples.append(PoseSample(str(row), image, t, q, _where(gt, line)))
    if not samples:
        raise DatasetFormatError(f"{gt}: no rows; expected one pose per image")

    splits: dict[str, list[PoseSample]] = {}
    for split in SPLITS:
        images_csv, poses_csv = root / f"{split}_images.csv", root / f"{split}_poses_gt.csv"
        if not images_csv.exists() and not poses_csv.exists():
            continue
        for p in (images_csv, poses_csv):
            if not p.is_file():
                raise DatasetFormatError(f"{p}: file not found; the {split} split needs both {images_csv.name} and {poses_csv.name}")
        names = _read_image_list(images_csv)
        poses = read_urso_poses(poses_csv, y_up)
        if not names:
            raise DatasetFormatError(f"{images_csv}: empty split; expected one image file name per line")
        if len(names) != len(poses):
            raise DatasetFormatError(
                f"{images_csv} lists {len(names)} images but {poses_csv} has {len(poses)} pose rows; "
                "expected the same number (row i of one is row i of the other)"
            )
        split_samples = []
        for (name, line), (t, q, pose_line) in zip(names, poses):
            image = root / name
            if not image.is_file():
                raise DatasetFormatError(f"{_where(images_csv, line)}: image {image} not found; expected an existing image file")
            stem = Path(name).name
            sample_id = stem[: -len("_rgb.png")] if stem.endswith("_rgb.png") else Path(name).stem
            # The split's pose must be gt.csv's pose of that image: catches split files out of step.
            if sample_id.isdigit() and int(sample_id) < len(samples):
                ref = samples[int(sample_id)]
                if not (np.allclose(t, ref.position, rtol=1e-6, atol=1e-6)
                        and abs(abs(float(np.dot(q, ref.quaternion))) - 1.0) < 1e-6):
                    raise DatasetFormatError(
                        f"{_where(poses_csv, pose_line)}: the pose of {name} (listed at {_where(images_csv, line)}) "
                        f"differs from {ref.origin}; expected the split files to follow gt.csv"
                    )
            split_samples.append(PoseSample(sample_id, image, t, q, _where(poses_csv, pose_line)))
        splits[split] = split_samples

    camera_json = root / "camera.json"
    if camera_json.is_file():
        k, size = _read_camera_json(camera_json)
    else:
        size = (cv.URSO_WIDTH, cv.URSO_HEIGHT)
        k = cv.urso_camera_matrix(size)
    return DatasetIndex(root, "urso", k, size, samples, splits, _read_metadata(root))


# --- SPEED / SPEED+ ----------------------------------------------------------------------------

def _speed_labels(path: Path, y_split: str) -> list[PoseSample]:
    entries = _load_json(path, "SPEED label JSON")
    if not isinstance(entries, list):
        raise DatasetFormatError(f"{path}: expected a JSON list of {{filename, q_vbs2tango, r_Vo2To_vbs_true}} objects")
    if not entries:
        raise DatasetFormatError(f"{path}: empty split; expected at least one labelled image")
    base = path.parent
    out = []
    for number, entry in enumerate(entries, start=1):
        where = f"{path} entry {number}"
        if not isinstance(entry, dict):
            raise DatasetFormatError(f"{where}: expected an object with filename, q_vbs2tango, r_Vo2To_vbs_true")
        missing = [k for k in ("filename", "q_vbs2tango", "r_Vo2To_vbs_true") if k not in entry]
        if missing:
            raise DatasetFormatError(f"{where}: missing key(s) {missing}; found {sorted(entry)}")
        q_raw, r_raw = entry["q_vbs2tango"], entry["r_Vo2To_vbs_true"]
        if not isinstance(q_raw, list) or len(q_raw) != 4:
            raise DatasetFormatError(f"{where}: q_vbs2tango = {q_raw!r}; expected a list of 4 numbers (scalar first)")
        if not isinstance(r_raw, list) or len(r_raw) != 3:
            raise DatasetFormatError(f"{where}: r_Vo2To_vbs_true = {r_raw!r}; expected a list of 3 numbers (metres)")
        q = np.array([_number(v, path, where, f"q_vbs2tango[{i}]") for i, v in enumerate(q_raw)])
        r = np.array([_number(v, path, where, f"r_Vo2To_vbs_true[{i}]") for i, v in enumerate(r_raw)])
        q = _check_pose(r, q, where, "r_Vo2To_vbs_true[2]")
        t, q = cv.speed_to_internal(r, q)
        name = str(entry["filename"])
        candidates = [base / "images" / y_split / name, base / "images" / name, base / name]
        image = next((c for c in candidates if c.is_file()), None)
        if image is None:
            raise DatasetFormatError(f"{where}: image {name!r} not found; looked for {[str(c) for c in candidates]}")
        out.append(PoseSample(Path(name).stem, image, t, q, where))
    return out


def read_speed(root: str | Path) -> DatasetIndex:
    """Read a SPEED / SPEED+ folder: ``camera.json`` and label lists ``train.json``, ``val.json`` or
    ``validation.json``, ``test.json`` (in the folder; images in ``images/<split>/``, ``images/`` or
    beside the JSON). A label list without poses (SPEED's unlabelled test set) is skipped with a warning."""
    root = Path(root)
    camera = next((p for p in (root / "camera.json", root.parent / "camera.json") if p.is_file()), None)
    if camera is None:
        raise DatasetFormatError(f"{root / 'camera.json'}: file not found; a SPEED folder needs camera.json")
    k, size = _read_camera_json(camera)
    splits: dict[str, list[PoseSample]] = {}
    for split, names in SPEED_SPLIT_FILES.items():
        path = next((root / n for n in names if (root / n).is_file()), None)
        if path is None:
            continue
        first = _load_json(path, "SPEED label JSON")
        if isinstance(first, list) and first and isinstance(first[0], dict) and "q_vbs2tango" not in first[0] \
                and all(isinstance(e, dict) and "q_vbs2tango" not in e for e in first):
            warnings.warn(f"{path}: no poses (an unlabelled test list); not used as a labelled split", stacklevel=2)
            continue
        splits[split] = _speed_labels(path, path.stem)
    if not splits:
        raise DatasetFormatError(f"{root}: no labelled SPEED split; looked for {sorted(sum(SPEED_SPLIT_FILES.values(), ()))}")
    samples = [s for split in SPLITS for s in splits.get(split, [])]
    return DatasetIndex(root, "speed", k, size, samples, splits, _read_metadata(root))


def _check_render_complete(index: DatasetIndex) -> DatasetIndex:
    """A folder that says it was rendered (dataset.json) must hold the images and size it says."""
    meta = index.metadata
    if meta.get("generator") != "pepso_lightning.data.render":
        return index
    where = index.root / "dataset.json"
    if meta.get("n") != len(index.samples):
        raise DatasetFormatError(f"{where}: says n={meta.get('n')!r} rendered images but {index.root / 'gt.csv'} has "
                                 f"{len(index.samples)} rows; an incomplete or altered render: render it again")
    if list(meta.get("size", [])) != list(index.image_size):
        raise DatasetFormatError(f"{where}: says size={meta.get('size')!r} but the camera is "
                                 f"{index.image_size[0]}x{index.image_size[1]}; an altered render: render it again")
    return index  # split files may be removed on purpose (a random split then)


def open_dataset(root: str | Path, y_up: bool = True) -> DatasetIndex:
    """Read whichever format ``root`` holds (URSO if it has gt.csv, SPEED if it has label JSONs)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: not a directory; expected an URSO or SPEED dataset folder")
    if ".tmp-" in root.name or ".old-" in root.name:  # render_dataset's names before the final rename
        raise DatasetFormatError(
            f"{root}: a renderer's temporary folder (an unfinished or interrupted render, renamed to its final "
            "name only when complete); use the finished folder or render again (pepso synth)")
    if (root / "gt.csv").exists() or any((root / f"{s}_poses_gt.csv").exists() for s in SPLITS):
        return _check_render_complete(read_urso(root, y_up))
    speed_files = [n for names in SPEED_SPLIT_FILES.values() for n in names]
    if any((root / n).exists() for n in speed_files):
        return read_speed(root)
    raise DatasetFormatError(
        f"{root}: neither an URSO folder (looked for gt.csv, {{train,val,test}}_poses_gt.csv) nor a SPEED "
        f"folder (looked for {', '.join(speed_files)} with camera.json)"
    )
