"""Readers (and label writers) of the URSO, SPEED and SPEED+ dataset layouts as their makers
release them, all into the internal convention of :mod:`.conventions`.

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..files import write_text_atomic
from . import conventions

SPLITS = ("train", "val", "test")
POSE_COLUMNS = ("x", "y", "z", "q1", "q2", "q3", "q4")
#: Poses as the writers take them: a sequence of vectors or an [N, 3] / [N, 4] array.
Poses = Sequence[Any] | np.ndarray
# The ICRA paper names the scalar q0 and lists it last: x,y,z,q1,q2,q3,q0.
POSE_COLUMNS_Q0 = ("x", "y", "z", "q1", "q2", "q3", "q0")
#: SPEED (2019) label lists in its root, and the split each becomes (images in images/<stem>/).
SPEED_LISTS = {
    "train.json": "train",
    "val.json": "val",
    "validation.json": "val",
    "test.json": "test",
    "real.json": "real",
    "real_test.json": "real_test",
}
#: SPEED+ (2021): domain folders under the speedplus/ root; synthetic holds the training lists.
SPEEDPLUS_DOMAINS = ("synthetic", "lightbox", "sunlamp")
SPEEDPLUS_LISTS = {
    "synthetic": {"train.json": "train", "validation.json": "val"},
    "lightbox": {"test.json": "test"},
    "sunlamp": {"test.json": "test"},
}
#: Pose keys of a SPEED entry: SPEED writes q_vbs2tango, SPEED+ q_vbs2tango_true; both r_Vo2To_vbs_true.
SPEED_QUATERNION_KEYS = ("q_vbs2tango", "q_vbs2tango_true")
SPEED_POSITION_KEY = "r_Vo2To_vbs_true"


class DatasetFormatError(InputError):
    """A dataset file does not hold what its format requires (the message says where and what)."""


@dataclass(frozen=True, eq=False)  # eq=False: identity equality (fields hold numpy arrays)
class PoseSample:
    """One labelled image, pose in the internal convention (see :mod:`.conventions`)."""

    sample_id: str
    image_path: Path
    position: np.ndarray | None  # float64 [3], metres, camera frame; None = unlabelled (predict only)
    quaternion: np.ndarray | None  # float64 [4], scalar last, w >= 0, body -> camera; None = unlabelled
    origin: str  # where the label came from, for error messages: "gt.csv line 5"

    @property
    def labelled(self) -> bool:
        return self.position is not None


@dataclass(frozen=True)
class DatasetIndex:
    """What a reader found in a dataset folder."""

    root: Path
    format: str  # "urso", "speed" or "speedplus"
    camera_matrix: np.ndarray  # float64 [3, 3], for images of image_size
    image_size: tuple[int, int]  # (width, height) of the image files, as the camera describes
    samples: list[PoseSample]  # the labelled samples of the train/val/test lists, file order
    splits: dict[str, list[PoseSample]] = field(default_factory=dict)  # labelled lists / split files
    metadata: dict[str, Any] = field(default_factory=dict)  # dataset.json, if any
    #: OpenCV distortion coefficients (k1, k2, p1, p2, k3) of the camera (SPEED+'s distCoeffs); None = none.
    dist_coeffs: np.ndarray | None = None
    #: label lists without poses (SPEED's test.json, real_test.json; SPEED+ 2021's lightbox/sunlamp
    #: test.json), by their path under the root, e.g. "real_test.json", "lightbox/test.json": predict only.
    unlabelled: dict[str, list[PoseSample]] = field(default_factory=dict)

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
    if abs(norm - 1.0) > conventions.UNIT_NORM_TOLERANCE:
        raise DatasetFormatError(
            f"{where}: the quaternion has norm {norm:.6g}; expected a unit quaternion "
            f"(|norm - 1| <= {conventions.UNIT_NORM_TOLERANCE:g}; closer ones are renormalised)"
        )
    if not t[2] > 0:
        raise DatasetFormatError(
            f"{where}: {depth_name} = {t[2]:g}; expected a depth > 0 (object in front of the camera)"
        )
    return q / norm


def _load_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetFormatError(f"{path}: cannot read {what} ({err})") from None


def _read_camera_json(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """camera.json: ours {width,height,fx,fy,cx,cy}, or SPEED+'s {Nu,Nv,cameraMatrix,...} or {Nu,Nv,fx,fy,ppx,ppy}."""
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
        k = conventions.camera_matrix(num("fx"), abs(num("fy")), num("cx"), num("cy"))
    elif "Nu" in data:
        width, height = int(num("Nu")), int(num("Nv"))
        if "cameraMatrix" in data:
            k = np.array(data["cameraMatrix"], dtype=np.float64)
            if k.shape != (3, 3) or not np.isfinite(k).all():
                raise DatasetFormatError(f"{path}: cameraMatrix must be a finite 3x3 list of lists")
        else:  # SPEED v1: focal length in metres and the pixel pitch
            fx, fy = num("fx") / num("ppx"), num("fy") / num("ppy")
            k = conventions.camera_matrix(fx, fy, width / 2.0, height / 2.0)
    else:
        raise DatasetFormatError(
            f"{path}: expected keys width,height,fx,fy,cx,cy (or SPEED's Nu,Nv,cameraMatrix); found {sorted(data)}"
        )
    # A negative fy is the URSONet reference's y-up sign; the reader's y flip already accounts for it.
    k[1, 1] = abs(k[1, 1])
    if k[0, 0] <= 0 or width <= 0 or height <= 0:
        raise DatasetFormatError(f"{path}: expected positive width, height and fx; got {width}, {height}, {k[0, 0]}")
    return k, (width, height)


def _read_dist_coeffs(path: Path) -> np.ndarray | None:
    """SPEED+'s ``distCoeffs`` (OpenCV order k1, k2, p1, p2, k3) from camera.json; None when absent."""
    data = _load_json(path, "camera JSON")
    if not isinstance(data, dict) or "distCoeffs" not in data:
        return None
    raw = data["distCoeffs"]
    flat = np.asarray(raw, dtype=object).ravel().tolist() if isinstance(raw, list) else None
    if flat is None or len(flat) not in (4, 5):
        raise DatasetFormatError(
            f"{path}: distCoeffs = {raw!r}; expected a list of 4 or 5 numbers (k1, k2, p1, p2[, k3])"
        )
    return np.array([_number(v, path, str(path), f"distCoeffs[{i}]") for i, v in enumerate(flat)])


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
        raise DatasetFormatError(
            f"{path}: file not found; expected an URSO pose CSV with header {','.join(POSE_COLUMNS)}"
        ) from None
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
            values = [_number(row[i], path, where, c) for i, c in zip(index, columns, strict=True)]
            t, q = np.array(values[:3]), np.array(values[3:])
            q = _check_pose(t, q, where, "z")
            t, q = conventions.urso_to_internal(t, q, y_up=y_up)
            out.append((t, q, line))
    return out


def urso_pose_rows(
    positions: Sequence | np.ndarray, quaternions: Sequence | np.ndarray, y_up: bool = True
) -> list[str]:
    """CSV rows ``x,y,z,q1,q2,q3,q4`` (``%.9g``) of internal poses, in UrsoNet's convention (the
    inverse of what :func:`read_urso_poses` does; see :mod:`.conventions`)."""
    positions, quaternions = list(positions), list(quaternions)
    if len(positions) != len(quaternions):
        raise ValueError(f"{len(positions)} positions but {len(quaternions)} quaternions; expected one of each per row")
    rows = []
    for i, (t, q) in enumerate(zip(positions, quaternions, strict=True)):
        t, q = np.asarray(t, np.float64).ravel(), np.asarray(q, np.float64).ravel()
        if t.shape != (3,) or q.shape != (4,) or not (np.isfinite(t).all() and np.isfinite(q).all()):
            raise ValueError(
                f"pose {i}: position {t.tolist()} / quaternion {q.tolist()}; expected 3 and 4 finite numbers"
            )
        tu, qu = conventions.internal_to_urso(t, q, y_up)
        rows.append(",".join(f"{v:.9g}" for v in (*tu, *qu)))  # 9 digits: float32-exact, float64 to ~1e-9
    return rows


def write_urso_poses(path: str | Path, positions: Sequence, quaternions: Sequence, y_up: bool = True) -> Path:
    """Write internal poses (position [3], quaternion (x, y, z, w) body -> camera) as an URSO pose
    CSV (``gt.csv`` or ``<split>_poses_gt.csv``: header ``x,y,z,q1,q2,q3,q4``) that UrsoNet reads
    and draws as the same pixels. Row ``i`` is image ``<i>_rgb.png`` in a ``gt.csv``. Atomic."""
    rows = urso_pose_rows(positions, quaternions, y_up)
    return write_text_atomic(path, "\n".join([",".join(POSE_COLUMNS), *rows]) + "\n")


def write_urso_folder_labels(
    folder: str | Path,
    positions: Poses,
    quaternions: Poses,
    splits: Mapping[str, Sequence[int] | np.ndarray],
    camera_matrix: np.ndarray,
    size: tuple[int, int],
    camera_note: str = "",
) -> Path:
    """The label files of an URSO folder whose image ``i`` is ``<i>_rgb.png``: ``gt.csv``, per split
    ``<split>_images.csv`` and ``<split>_poses_gt.csv`` (rows of ``gt.csv``, in index order), and
    ``camera.json`` (``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy`` of ``camera_matrix``, OpenCV
    frame). :func:`read_urso` reads them back as the same poses. Each file is written atomically."""
    folder = Path(folder)
    positions, quaternions = list(positions), list(quaternions)
    write_urso_poses(folder / "gt.csv", positions, quaternions)
    for name, ids in splits.items():
        ids = sorted(int(i) for i in ids)
        write_text_atomic(folder / f"{name}_images.csv", "".join(f"{i}_rgb.png\n" for i in ids))
        write_urso_poses(folder / f"{name}_poses_gt.csv", [positions[i] for i in ids], [quaternions[i] for i in ids])
    k = np.asarray(camera_matrix, dtype=np.float64)
    camera: dict[str, Any] = {
        "width": int(size[0]),
        "height": int(size[1]),
        "fx": float(k[0, 0]),
        "fy": float(k[1, 1]),
        "cx": float(k[0, 2]),
        "cy": float(k[1, 2]),
    }
    if camera_note:
        camera["note"] = camera_note
    write_text_atomic(folder / "camera.json", json.dumps(camera, indent=1) + "\n")
    return folder


def _read_image_list(path: Path) -> list[tuple[str, int]]:
    out = []
    with path.open(newline="") as handle:
        for line, row in enumerate(csv.reader(handle), start=1):
            name = row[0].strip() if row else ""
            if not name:
                raise DatasetFormatError(f"{_where(path, line)}: empty line; expected an image file name")
            out.append((name, line))
    return out


def _urso_samples(root: Path, gt: Path, y_up: bool) -> list[PoseSample]:
    """One sample per ``gt.csv`` row, the image ``<row>_rgb.png`` beside it."""
    samples = []
    for row, (t, q, line) in enumerate(read_urso_poses(gt, y_up)):
        image = root / f"{row}_rgb.png"
        if not image.is_file():
            raise DatasetFormatError(
                f"{_where(gt, line)}: image {image} not found; expected <row>_rgb.png for each row"
            )
        samples.append(PoseSample(str(row), image, t, q, _where(gt, line)))
    if not samples:
        raise DatasetFormatError(f"{gt}: no rows; expected one pose per image")
    return samples


def _check_follows_gt(sample: PoseSample, samples: list[PoseSample], where: str, listed_at: str) -> None:
    """The split's pose of an image must be gt.csv's pose of it: catches split files out of step."""
    if not (sample.sample_id.isdigit() and int(sample.sample_id) < len(samples)):
        return
    ref = samples[int(sample.sample_id)]
    assert ref.position is not None and ref.quaternion is not None  # gt.csv rows are labelled
    assert sample.position is not None and sample.quaternion is not None
    same_t = np.allclose(sample.position, ref.position, rtol=1e-6, atol=1e-6)
    same_q = abs(abs(float(np.dot(sample.quaternion, ref.quaternion))) - 1.0) < 1e-6
    if not (same_t and same_q):
        raise DatasetFormatError(
            f"{where}: the pose of {sample.image_path.name} (listed at {listed_at}) differs from {ref.origin}; "
            "expected the split files to follow gt.csv"
        )


def _urso_split(root: Path, split: str, samples: list[PoseSample], y_up: bool) -> list[PoseSample] | None:
    """The samples of ``<split>_images.csv`` + ``<split>_poses_gt.csv``, None when the split has neither."""
    images_csv, poses_csv = root / f"{split}_images.csv", root / f"{split}_poses_gt.csv"
    if not images_csv.exists() and not poses_csv.exists():
        return None
    for p in (images_csv, poses_csv):
        if not p.is_file():
            raise DatasetFormatError(
                f"{p}: file not found; the {split} split needs both {images_csv.name} and {poses_csv.name}"
            )
    names = _read_image_list(images_csv)
    poses = read_urso_poses(poses_csv, y_up)
    if not names:
        raise DatasetFormatError(f"{images_csv}: empty split; expected one image file name per line")
    if len(names) != len(poses):
        raise DatasetFormatError(
            f"{images_csv} lists {len(names)} images but {poses_csv} has {len(poses)} pose rows; "
            "expected the same number (row i of one is row i of the other)"
        )
    out = []
    for (name, line), (t, q, pose_line) in zip(names, poses, strict=True):
        image = root / name
        if not image.is_file():
            raise DatasetFormatError(
                f"{_where(images_csv, line)}: image {image} not found; expected an existing image file"
            )
        stem = Path(name).name
        sample_id = stem[: -len("_rgb.png")] if stem.endswith("_rgb.png") else Path(name).stem
        sample = PoseSample(sample_id, image, t, q, _where(poses_csv, pose_line))
        _check_follows_gt(sample, samples, _where(poses_csv, pose_line), _where(images_csv, line))
        out.append(sample)
    return out


def read_urso(root: str | Path, y_up: bool = True) -> DatasetIndex:
    """Read an URSO-layout folder: ``gt.csv``, ``<id>_rgb.png``, optional split files and camera.json."""
    root = Path(root)
    gt = root / "gt.csv"
    if not gt.is_file():
        raise DatasetFormatError(f"{gt}: file not found; an URSO folder needs gt.csv (header {','.join(POSE_COLUMNS)})")
    samples = _urso_samples(root, gt, y_up)
    splits: dict[str, list[PoseSample]] = {}
    for split in SPLITS:
        split_samples = _urso_split(root, split, samples, y_up)
        if split_samples is not None:
            splits[split] = split_samples
    camera_json = root / "camera.json"
    if camera_json.is_file():
        k, size = _read_camera_json(camera_json)
    else:
        size = (conventions.URSO_WIDTH, conventions.URSO_HEIGHT)
        k = conventions.urso_camera_matrix(size)
    return DatasetIndex(root, "urso", k, size, samples, splits, _read_metadata(root))


# --- SPEED / SPEED+ ----------------------------------------------------------------------------


def _speed_list(path: Path, stem: str) -> tuple[bool, list[PoseSample], str | None]:
    """One SPEED label list: (labelled, samples, the quaternion key used). Entries are
    ``{"filename", "q_vbs2tango" | "q_vbs2tango_true" (scalar first), "r_Vo2To_vbs_true"}``, or
    ``{"filename"}`` alone in an unlabelled list. Images in ``images/<stem>/``, ``images/`` or beside."""
    entries = _load_json(path, "SPEED label JSON")
    if not isinstance(entries, list):
        raise DatasetFormatError(
            f"{path}: expected a JSON list of {{filename, q_vbs2tango (or q_vbs2tango_true), "
            f"{SPEED_POSITION_KEY}}} objects; found a {type(entries).__name__}"
        )
    if not entries:
        raise DatasetFormatError(f"{path}: empty split; expected at least one image entry")
    pose_keys = (*SPEED_QUATERNION_KEYS, SPEED_POSITION_KEY)
    labelled = any(isinstance(e, dict) and any(k in e for k in pose_keys) for e in entries)
    base = path.parent
    out, q_key_used = [], None
    for number, entry in enumerate(entries, start=1):
        where = f"{path} entry {number}"
        if not isinstance(entry, dict) or "filename" not in entry:
            found = sorted(entry) if isinstance(entry, dict) else type(entry).__name__
            raise DatasetFormatError(
                f"{where}: missing key 'filename'; expected an object with filename"
                f"{', a quaternion and ' + SPEED_POSITION_KEY if labelled else ''}; found {found}"
            )
        file_name = entry["filename"]
        if not isinstance(file_name, str) or not file_name:
            raise DatasetFormatError(f"{where}: filename = {file_name!r}; expected an image file name")
        candidates = [base / "images" / stem / file_name, base / "images" / file_name, base / file_name]
        image = next((c for c in candidates if c.is_file()), None)
        if image is None:
            raise DatasetFormatError(
                f"{where}: image {file_name!r} not found; looked for {[str(c) for c in candidates]}"
            )
        if not labelled:
            out.append(PoseSample(Path(file_name).stem, image, None, None, where))
            continue
        q_key = next((k for k in SPEED_QUATERNION_KEYS if k in entry), None)
        missing = ([] if q_key else ["q_vbs2tango (or q_vbs2tango_true)"]) + (
            [] if SPEED_POSITION_KEY in entry else [SPEED_POSITION_KEY]
        )
        if missing:
            raise DatasetFormatError(
                f"{where}: missing key(s) {missing}; found {sorted(entry)} (the list's other "
                "entries have poses: expected every entry labelled)"
            )
        q_key_used = q_key_used or q_key
        q_raw, r_raw = entry[q_key], entry[SPEED_POSITION_KEY]
        if not isinstance(q_raw, list) or len(q_raw) != 4:
            raise DatasetFormatError(f"{where}: {q_key} = {q_raw!r}; expected a list of 4 numbers (scalar first)")
        if not isinstance(r_raw, list) or len(r_raw) != 3:
            raise DatasetFormatError(
                f"{where}: {SPEED_POSITION_KEY} = {r_raw!r}; expected a list of 3 numbers (metres)"
            )
        q = np.array([_number(v, path, where, f"{q_key}[{i}]") for i, v in enumerate(q_raw)])
        r = np.array([_number(v, path, where, f"{SPEED_POSITION_KEY}[{i}]") for i, v in enumerate(r_raw)])
        q = _check_pose(r, q, where, f"{SPEED_POSITION_KEY}[2]")
        t, q = conventions.speed_to_internal(r, q)
        out.append(PoseSample(Path(file_name).stem, image, t, q, where))
    return labelled, out, q_key_used


def _speed_camera(root: Path, speedplus_keys: bool) -> tuple[np.ndarray, tuple[int, int], np.ndarray | None]:
    """camera.json in ``root`` or its parent; SPEED (2019) has none: its fixed camera then."""
    camera = next((p for p in (root / "camera.json", root.parent / "camera.json") if p.is_file()), None)
    if camera is not None:
        k, size = _read_camera_json(camera)
        return k, size, _read_dist_coeffs(camera)
    if speedplus_keys:  # SPEED+'s camera differs from SPEED's and has distortion: never guess it
        raise DatasetFormatError(
            f"{root / 'camera.json'}: file not found (nor in {root.parent}); the labels use "
            "SPEED+'s q_vbs2tango_true, and a SPEED+ folder needs speedplus/camera.json"
        )
    return conventions.speed_camera_matrix(), (conventions.SPEED_WIDTH, conventions.SPEED_HEIGHT), None


def _speed_index(root: Path, lists: list[tuple[Path, str, str]], fmt: str) -> DatasetIndex:
    """Read ``lists`` [(json path, split name, images stem)] into one index."""
    splits: dict[str, list[PoseSample]] = {}
    unlabelled: dict[str, list[PoseSample]] = {}
    plus_keys = False
    for path, split, stem in lists:
        labelled, samples, q_key = _speed_list(path, stem)
        plus_keys |= q_key == "q_vbs2tango_true"
        if labelled:
            if split in splits:
                raise DatasetFormatError(
                    f"{path}: a second {split!r} list (also {splits[split][0].origin.split(' entry')[0]}); "
                    "expected one list per split"
                )
            splits[split] = samples
        else:
            unlabelled[path.relative_to(root).as_posix()] = samples
    if not splits and not unlabelled:
        raise DatasetFormatError(f"{root}: no SPEED label list found")
    k, size, dist = _speed_camera(root, plus_keys or fmt == "speedplus")
    samples = [s for split in SPLITS for s in splits.get(split, [])]
    return DatasetIndex(root, fmt, k, size, samples, splits, _read_metadata(root), dist, unlabelled)


def read_speed(root: str | Path) -> DatasetIndex:
    """Read a SPEED folder as ESA released it (2019): ``train.json`` (labelled, images/train/),
    ``test.json`` and ``real_test.json`` (file names only; images/test/, images/real_test/),
    ``real.json`` (labelled, images/real/); no camera.json: SPEED's fixed camera. Also one SPEED+
    domain folder (``speedplus/synthetic``: train.json, validation.json, images/; camera.json in the
    parent). Labelled lists become splits (train.json -> "train", val.json / validation.json ->
    "val", a labelled test.json -> "test", real.json -> "real"); unlabelled ones go to
    ``index.unlabelled`` under their file name (for predict)."""
    root = Path(root)
    lists = [(root / name, split, Path(name).stem) for name, split in SPEED_LISTS.items() if (root / name).is_file()]
    if not lists:
        raise DatasetFormatError(f"{root}: no SPEED label list; looked for {', '.join(SPEED_LISTS)}")
    return _speed_index(root, lists, "speed")


def read_speedplus(root: str | Path, domain: str = "synthetic") -> DatasetIndex:
    """Read the SPEED+ tree as SLAB released it (2021), from its ``speedplus/`` root: ``camera.json``
    (cameraMatrix, distCoeffs, Nu, Nv, ...), ``synthetic/train.json`` and ``synthetic/validation.json``
    (entries with q_vbs2tango_true, r_Vo2To_vbs_true; images in synthetic/images/), and the
    ``lightbox/`` and ``sunlamp/`` domains (test.json, images/). The synthetic lists are the "train"
    and "val" splits; ``domain`` picks the test domain: "lightbox" or "sunlamp" makes its test.json
    the "test" split when labelled, else an unlabelled list ("lightbox/test.json") for predict;
    "synthetic" has no test list. The camera's distCoeffs are kept on the index."""
    root = Path(root)
    if domain not in SPEEDPLUS_DOMAINS:
        raise ValueError(f"domain={domain!r}: expected one of {SPEEDPLUS_DOMAINS}")
    if not (root / "camera.json").is_file():
        raise DatasetFormatError(
            f"{root / 'camera.json'}: file not found; the SPEED+ root holds camera.json "
            "beside synthetic/, lightbox/ and sunlamp/"
        )
    lists = []
    for d in ("synthetic",) + ((domain,) if domain != "synthetic" else ()):
        folder = root / d
        if not folder.is_dir():
            raise DatasetFormatError(f"{folder}: not found; domain={domain!r} needs the {d}/ folder of SPEED+")
        for name, split in SPEEDPLUS_LISTS[d].items():
            if (folder / name).is_file():
                lists.append((folder / name, split, "images"))
    if not any(split == "train" for _, split, _ in lists):
        raise DatasetFormatError(
            f"{root / 'synthetic' / 'train.json'}: file not found; SPEED+ trains on synthetic/train.json"
        )
    if domain != "synthetic" and not any(p.parent.name == domain for p, _, _ in lists):
        raise DatasetFormatError(
            f"{root / domain / 'test.json'}: file not found; expected the {domain} domain's test.json"
        )
    return _speed_index(root, lists, "speedplus")


def speed_label_entries(
    filenames: Sequence[str],
    positions: Poses | None = None,
    quaternions: Poses | None = None,
    speedplus: bool = False,
) -> list[dict]:
    """SPEED label entries of internal poses: ``{"filename", "q_vbs2tango" (scalar first, >= 0),
    "r_Vo2To_vbs_true"}``; ``speedplus=True`` names the quaternion ``q_vbs2tango_true`` as SPEED+
    does. Without poses: ``{"filename"}`` only (an unlabelled list)."""
    names = [str(n) for n in filenames]
    if (positions is None) != (quaternions is None):
        raise ValueError("positions and quaternions: give both or neither")
    if positions is None:
        return [{"filename": n} for n in names]
    assert quaternions is not None  # both or neither, checked above
    positions, quaternions = list(positions), list(quaternions)
    if not len(names) == len(positions) == len(quaternions):
        raise ValueError(
            f"{len(names)} file names, {len(positions)} positions, {len(quaternions)} quaternions; "
            "expected one of each per entry"
        )
    q_key = SPEED_QUATERNION_KEYS[1] if speedplus else SPEED_QUATERNION_KEYS[0]
    out = []
    for i, (n, t, q) in enumerate(zip(names, positions, quaternions, strict=True)):
        t, q = np.asarray(t, np.float64).ravel(), np.asarray(q, np.float64).ravel()
        if t.shape != (3,) or q.shape != (4,) or not (np.isfinite(t).all() and np.isfinite(q).all()):
            raise ValueError(f"entry {i + 1} ({n}): expected a position of 3 and a quaternion of 4 finite numbers")
        r, q_wxyz = conventions.internal_to_speed(t, q)
        out.append({"filename": n, q_key: [float(v) for v in q_wxyz], SPEED_POSITION_KEY: [float(v) for v in r]})
    return out


def write_speed_labels(
    path: str | Path,
    filenames: Sequence[str],
    positions: Poses | None = None,
    quaternions: Poses | None = None,
    speedplus: bool = False,
) -> Path:
    """Write a SPEED / SPEED+ label JSON (:func:`speed_label_entries`) that :func:`read_speed`, ESA's
    and SLAB's utilities read as the same poses. Atomic."""
    entries = speed_label_entries(filenames, positions, quaternions, speedplus)
    return write_text_atomic(path, json.dumps(entries, indent=1) + "\n")


def is_speedplus_root(root: Path) -> bool:
    return (root / "synthetic").is_dir() and (root / "synthetic" / "train.json").is_file()


def _check_render_complete(index: DatasetIndex) -> DatasetIndex:
    """A folder that says it was rendered (dataset.json) must hold the images and size it says."""
    meta = index.metadata
    if meta.get("generator") != "pepso_lightning.data.render":
        return index
    where = index.root / "dataset.json"
    if not isinstance(meta.get("renderer_version"), int) or meta["renderer_version"] < 2:
        # Version 1 wrote gt.csv quaternions as the inverse rotation of UrsoNet's convention.
        raise DatasetFormatError(
            f"{where}: renderer_version={meta.get('renderer_version')!r}; renders before "
            "version 2 wrote gt.csv in the old (inverse) rotation convention: render it again "
            "(pepso synth --overwrite, or delete the folder)"
        )
    if meta.get("n") != len(index.samples):
        raise DatasetFormatError(
            f"{where}: says n={meta.get('n')!r} rendered images but {index.root / 'gt.csv'} has "
            f"{len(index.samples)} rows; an incomplete or altered render: render it again"
        )
    if list(meta.get("size", [])) != list(index.image_size):
        raise DatasetFormatError(
            f"{where}: says size={meta.get('size')!r} but the camera is "
            f"{index.image_size[0]}x{index.image_size[1]}; an altered render: render it again"
        )
    return index  # split files may be removed on purpose (a random split then)


def open_dataset(root: str | Path, y_up: bool = True, domain: str = "synthetic") -> DatasetIndex:
    """Read whichever format ``root`` holds: URSO (gt.csv or split pose files), the SPEED+ root
    (synthetic/train.json beside camera.json; ``domain`` = its test domain), or a SPEED folder (label
    JSONs in it)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: not a directory; expected an URSO, SPEED or SPEED+ dataset folder")
    if ".tmp-" in root.name or ".old-" in root.name:  # render_dataset's names before the final rename
        raise DatasetFormatError(
            f"{root}: a renderer's temporary folder (an unfinished or interrupted render, renamed to its final "
            "name only when complete); use the finished folder or render again (pepso synth)"
        )
    if (root / "gt.csv").exists() or any((root / f"{s}_poses_gt.csv").exists() for s in SPLITS):
        return _check_render_complete(read_urso(root, y_up))
    if is_speedplus_root(root):
        return read_speedplus(root, domain)
    if any((root / n).exists() for n in SPEED_LISTS):
        return read_speed(root)
    raise DatasetFormatError(
        f"{root}: neither an URSO folder (looked for gt.csv, {{train,val,test}}_poses_gt.csv), nor the SPEED+ "
        f"root (synthetic/train.json), nor a SPEED folder (looked for {', '.join(SPEED_LISTS)})"
    )
