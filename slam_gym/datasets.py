"""Recorded data sets: a registry with checksums, a data-directory lookup, and readers of the original file formats.

The data files are never part of this project. They live in a *data directory* (the ``path`` argument, else the
``SLAM_GYM_DATA`` environment variable) laid out like the project's shared data folder::

    <data dir>/phd_synthetic/Environment_SLAM.mat
    <data dir>/victoria_park/{measurements,inputs,gps}.dat
    <data dir>/mrclam/MRCLAM_Dataset7/{Barcodes,Landmark_Groundtruth,RobotN_{Odometry,Measurement,Groundtruth}}.dat

:data:`DATASETS` names every file of every data set with its SHA-256 digest and the place to download it from.
:func:`require` checks that a data set is there and intact (digests are cached per file path, size and mtime, so a
second call costs a few ``stat`` calls) and says what to download where when it is not. The readers
(:func:`load_phd_synthetic`, :func:`load_victoria_park`, :func:`load_mrclam`) return frozen dataclasses of read-only
numpy arrays and refuse malformed files with :class:`DataCorruptError`, naming the file and the line.

References
----------
- PHD-SLAM 3.0 synthetic world: Kaltiokallio et al., "A Multihypotheses Importance Density for SLAM in Cluttered
  Scenarios", IEEE T-RO 40, 2024, pp. 1019-1035.
- Victoria Park: Guivant and Nebot, "Optimization of the simultaneous localization and map-building algorithm for
  real-time implementation", IEEE T-RA 17(3), 2001, pp. 242-257.
- MRCLAM: Leung, Halpern, Barfoot and Liu, "The UTIAS multi-robot cooperative localization and mapping dataset",
  IJRR 30(8), 2011, pp. 969-974.
"""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path, PurePosixPath
from types import MappingProxyType

import numpy as np

__all__ = [
    "DATA_ENV",
    "DataNotFoundError",
    "DataCorruptError",
    "DatasetInfo",
    "DATASETS",
    "MRCLAM_DATASETS",
    "MRCLAM_NUMBERS",
    "mrclam_info",
    "MRCLAM_ROBOTS",
    "data_dir",
    "require",
    "PHD_SYNTHETIC_START_POSE",
    "PhdSyntheticWorld",
    "load_phd_synthetic",
    "VictoriaParkVehicle",
    "VICTORIA_PARK_VEHICLE",
    "VictoriaPark",
    "load_victoria_park",
    "MrclamRobot",
    "load_mrclam",
]

DATA_ENV = "SLAM_GYM_DATA"  #: environment variable naming the data directory

_LAYOUT_HINT = (
    f"set {DATA_ENV} to a folder laid out like the shared data folder "
    "(phd_synthetic/, victoria_park/, mrclam/MRCLAM_Dataset7/; see slam_gym.datasets.DATASETS for every file)"
)


class DataNotFoundError(FileNotFoundError):
    """The data directory, or a file of a data set, is not there. The message says what to download where."""


class DataCorruptError(ValueError):
    """A data file is there but is not what it should be: wrong checksum, malformed row, truncated, missing variable."""


# ---------------------------------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------------------------------

_HEX64 = re.compile(r"[0-9a-f]{64}")


def _relative_posix(value: str, what: str) -> None:
    p = PurePosixPath(value)
    if not value or p.is_absolute() or ".." in p.parts or "\\" in value:
        raise ValueError(f"{what} must be a relative POSIX path without '..', got {value!r}")


@dataclass(frozen=True)
class DatasetInfo:
    """One registered data set: where its files lie in the data directory, their digests, where to get them.

    Attributes
    ----------
    name : str, registry key (``"victoria_park"``)
    folder : str, the data set's folder relative to the data directory (POSIX separators)
    files : tuple of str, the data files, relative to ``folder``
    sha256 : mapping file -> lowercase hex SHA-256 digest, one entry per file of ``files``; empty for a data set whose
        files are not pinned (read only with ``allow_unpinned``, see :func:`require`)
    url : str, where to download the files from
    citation : str, the reference to cite when using the data
    source : str, where in ``url`` the files are, and any note a downloader needs
    rows : mapping file -> number of data rows of a text file (a file with fewer is truncated); may omit files
    """

    name: str
    folder: str
    files: tuple[str, ...]
    sha256: Mapping[str, str] = field(hash=False)
    url: str
    citation: str
    source: str = ""
    rows: Mapping[str, int] = field(default_factory=dict, hash=False)

    def __post_init__(self):
        if not self.name:
            raise ValueError("DatasetInfo.name must be a non-empty string")
        _relative_posix(self.folder, f"DatasetInfo.folder of {self.name!r}")
        files = tuple(self.files)
        if not files:
            raise ValueError(f"DatasetInfo.files of {self.name!r} must name at least one file")
        if len(set(files)) != len(files):
            raise ValueError(f"DatasetInfo.files of {self.name!r} has duplicates: {files}")
        for f in files:
            _relative_posix(f, f"DatasetInfo.files entry of {self.name!r}")
        sha = dict(self.sha256)
        if sha and set(sha) != set(files):
            raise ValueError(
                f"DatasetInfo.sha256 of {self.name!r} must have exactly one digest per file (or none: unpinned); "
                f"missing {sorted(set(files) - set(sha))}, extra {sorted(set(sha) - set(files))}"
            )
        for f, digest in sha.items():
            if not isinstance(digest, str) or not _HEX64.fullmatch(digest):
                raise ValueError(
                    f"DatasetInfo.sha256[{f!r}] of {self.name!r} must be 64 lowercase hex digits, got {digest!r}"
                )
        rows = dict(self.rows)
        for f, n in rows.items():
            if f not in files:
                raise ValueError(f"DatasetInfo.rows of {self.name!r} names {f!r}, which is not in files")
            if not isinstance(n, int) or n < 1:
                raise ValueError(f"DatasetInfo.rows[{f!r}] of {self.name!r} must be a positive int, got {n!r}")
        if not self.url.startswith(("http://", "https://")):
            raise ValueError(f"DatasetInfo.url of {self.name!r} must be an http(s) URL, got {self.url!r}")
        object.__setattr__(self, "files", files)
        object.__setattr__(self, "sha256", MappingProxyType(sha))
        object.__setattr__(self, "rows", MappingProxyType(rows))

    def folder_in(self, root: str | os.PathLike) -> Path:
        """The data set's folder inside the data directory ``root``."""
        return Path(root).joinpath(*PurePosixPath(self.folder).parts)

    def file_in(self, root: str | os.PathLike, file: str) -> Path:
        """Full path of one of ``files`` inside the data directory ``root``."""
        if file not in self.files:
            raise ValueError(f"{file!r} is not a file of data set {self.name!r}; its files are {list(self.files)}")
        return self.folder_in(root).joinpath(*PurePosixPath(file).parts)

    @property
    def pinned(self) -> bool:
        """Whether the files have registered digests (an unpinned data set is read only on request)."""
        return bool(self.sha256)

    def where(self) -> str:
        """Download location for messages: the URL and, when given, where in it the files are."""
        return f"{self.url} ({self.source})" if self.source else self.url


_MRCLAM_ROWS = {  # data rows (after the four '#' header lines) of each robot's files, data set 7
    1: (58598, 3228, 58389),
    2: (60936, 4518, 56529),
    3: (55085, 5399, 53545),
    4: (62207, 2377, 63081),
    5: (59787, 4760, 58414),
}  # (odometry, measurement, ground truth)

DATASETS: dict[str, DatasetInfo] = {
    info.name: info
    for info in (
        DatasetInfo(
            name="phd_synthetic",
            folder="phd_synthetic",
            files=("Environment_SLAM.mat",),
            sha256={"Environment_SLAM.mat": "55c29da7f6c109d7f650fc56b0918cac044186313cafcc17d7af5ec9ce86df0f"},
            url="https://github.com/okaltiok/PHD-SLAM-3.0",
            source="file 'Synthetic Data/measurements/SD data set/Environment_SLAM.mat', commit 35a64de",
            citation=(
                "O. Kaltiokallio, R. Hostettler, Y. Ge, H. Kim, J. Talvitie, H. Wymeersch and M. Valkama, "
                "\"A Multihypotheses Importance Density for SLAM in Cluttered Scenarios\", "
                "IEEE Transactions on Robotics 40, 2024, pp. 1019-1035"
            ),
        ),
        DatasetInfo(
            name="victoria_park",
            folder="victoria_park",
            files=("measurements.dat", "inputs.dat", "gps.dat"),
            sha256={
                "measurements.dat": "b0737e2d312cbb80d466a8f1d6048e11dd06939a5ffb63becc8b954cde149746",
                "inputs.dat": "94353fa7a529f8a9e9770e69363d27472fe414f3637a107dce54a7f8db96e7d8",
                "gps.dat": "944657cdaacdb9c421bf3a7ec1af95f05a8b9fefb513374f1f617bacc5426c07",
            },
            rows={"measurements.dat": 52974, "inputs.dat": 61945, "gps.dat": 4466},
            # The files read here are kykleung/RFS-SLAM's ASCII conversion; ACFR's page serves the .mat originals.
            url="https://github.com/kykleung/RFS-SLAM",
            source=(
                "folder 'data/VictoriaPark/', commit aa5170be: the ASCII conversion of ACFR's aa3_dr.mat, "
                "aa3_lsr2.mat and aa3_gpsx.mat from http://www-personal.acfr.usyd.edu.au/nebot/victoria_park.htm"
            ),
            citation=(
                "J. Guivant and E. Nebot, \"Optimization of the simultaneous localization and map-building "
                "algorithm for real-time implementation\", IEEE Transactions on Robotics and Automation 17(3), "
                "2001, pp. 242-257"
            ),
        ),
        DatasetInfo(
            name="mrclam7",
            folder="mrclam/MRCLAM_Dataset7",
            files=(
                "Barcodes.dat",
                "Landmark_Groundtruth.dat",
                *(f"Robot{r}_{kind}.dat" for r in range(1, 6) for kind in ("Groundtruth", "Measurement", "Odometry")),
            ),
            sha256={
                "Barcodes.dat": "4b4f4d9e65c452f58a6df2e02f25b5aced4300bd32cfbdb0acd8439692f09683",
                "Landmark_Groundtruth.dat": "eb401c2c97f8bcf827dd3c0695b4c8a71c495a217b0aa6f5465fe84bfda71345",
                "Robot1_Groundtruth.dat": "bc03c2f7ff2735a013fd7e7538de3e3b015f216d1074dc5c27747efdf6409371",
                "Robot1_Measurement.dat": "83620487d6116c46d1695f7efa7bacf2c9998d700fe291a14cd34c090d082018",
                "Robot1_Odometry.dat": "3f91fa6b20e11fe294b637e638569d8b593972f4ae86c434951638ad595a5e38",
                "Robot2_Groundtruth.dat": "776cbb8d88ce1c248a88f66bff3fff6ecbbecd898bb41e69b831d2afdaa207f8",
                "Robot2_Measurement.dat": "f6f3ba34a4f45d4cb31f5b325559e711a9dcc020dd15362a8e305ba22b1d3970",
                "Robot2_Odometry.dat": "1076d5faf88c6478089cf58aa03704891681af00de90f040e7d209ac1905bc45",
                "Robot3_Groundtruth.dat": "3787a099121c2b145a2f117c319e14b239459d137d862b7dd3ebbed24ca829f0",
                "Robot3_Measurement.dat": "00c7bedd312294408d37be3173817deb40c59abe0e6be67b4ddaabf3e27c0f02",
                "Robot3_Odometry.dat": "a174b6783e92e3021b9a9a633ba5fde6521414e9f8ac301f41db1b3ed53e9fb3",
                "Robot4_Groundtruth.dat": "05cd3680c40212a7d4fc8f47f555537da0504b100efeeea9383a1cf85543c069",
                "Robot4_Measurement.dat": "5e9f9f8e7b4f8fc760a9fae1bacffdef79f1fad0e3782d6296e85167fd9b4c3a",
                "Robot4_Odometry.dat": "aac1385c268c3b6b6766c0b5afe2e4967529b66e38080d6fda37e265bb1b1008",
                "Robot5_Groundtruth.dat": "76d57915e69187b886272b2f9b8ec146e84ee48b13f1ac70ddd3ec21971d7089",
                "Robot5_Measurement.dat": "e0661e267a3b947f28e442735a45223bfdef6843d69944eedc6e295cd570366a",
                "Robot5_Odometry.dat": "03f3fdb98aeed0c509480428a6313764b51cbb06c1cc4ce7dc1ea9a277e7fe1e",
            },
            rows={
                "Barcodes.dat": 20,
                "Landmark_Groundtruth.dat": 15,
                **{
                    f"Robot{r}_{kind}.dat": n
                    for r, counts in _MRCLAM_ROWS.items()
                    for kind, n in zip(("Odometry", "Measurement", "Groundtruth"), counts)
                },
            },
            url="http://asrl.utias.utoronto.ca/datasets/mrclam/",
            source="'MRCLAM_Dataset7' archive; its .dat files unmodified",
            citation=(
                "K. Y. K. Leung, Y. Halpern, T. D. Barfoot and H. H. T. Liu, \"The UTIAS multi-robot cooperative "
                "localization and mapping dataset\", International Journal of Robotics Research 30(8), 2011, "
                "pp. 969-974"
            ),
        ),
    )
}

MRCLAM_DATASETS: dict[int, str] = {7: "mrclam7"}  #: MRCLAM data sets with pinned files: number -> registry name
MRCLAM_NUMBERS = range(1, 10)  #: the MRCLAM data sets (1..9); those not in MRCLAM_DATASETS are read unpinned
MRCLAM_ROBOTS = range(1, 6)  #: robot numbers of an MRCLAM data set


def mrclam_info(dataset: int) -> DatasetInfo:
    """The data set entry of MRCLAM data set ``dataset`` (1..9), in the layout of data set 7
    (``mrclam/MRCLAM_Dataset<n>/``, the same file names).

    Data set 7 is registered with pinned digests and row counts; the others are unpinned: their files are read only
    with ``allow_unpinned=True`` (:func:`require`), and without the row-count check.
    """
    if isinstance(dataset, bool) or not isinstance(dataset, (int, np.integer)) or dataset not in MRCLAM_NUMBERS:
        raise ValueError(f"MRCLAM data set must be an integer in {MRCLAM_NUMBERS.start}..{MRCLAM_NUMBERS.stop - 1}, "
                         f"got {dataset!r} (pinned: {sorted(MRCLAM_DATASETS)})")
    dataset = int(dataset)
    if dataset in MRCLAM_DATASETS:
        return DATASETS[MRCLAM_DATASETS[dataset]]
    seven = DATASETS[MRCLAM_DATASETS[7]]
    return DatasetInfo(name=f"mrclam{dataset}", folder=f"mrclam/MRCLAM_Dataset{dataset}", files=seven.files,
                       sha256={}, url=seven.url, citation=seven.citation,
                       source=f"'MRCLAM_Dataset{dataset}' archive; its .dat files unmodified (digests not pinned here)")


# ---------------------------------------------------------------------------------------------------------------------
# Data directory, presence and integrity
# ---------------------------------------------------------------------------------------------------------------------


def data_dir(path: str | os.PathLike | None = None) -> Path:
    """The data directory: ``path`` if given, else the ``SLAM_GYM_DATA`` environment variable.

    Raises
    ------
    DataNotFoundError
        When neither is given (an empty variable counts as unset), or the folder does not exist.
    """
    if path is not None:
        root, origin = Path(path).expanduser(), "the data_dir / path argument"
    else:
        env = os.environ.get(DATA_ENV, "")
        if not env:
            # gym.make and `slam-gym run --env-kwarg` take the folder as data_dir; only the loaders call it path
            raise DataNotFoundError(f"no data directory: pass data_dir=... (gym.make / --env-kwarg) or path=... "
                                    f"(the loaders), or {_LAYOUT_HINT}")
        root, origin = Path(env).expanduser(), f"{DATA_ENV}={env!r}"
    if not root.is_dir():
        what = "is not a folder" if root.exists() else "does not exist"
        raise DataNotFoundError(f"data directory {str(root)!r} (from {origin}) {what}: {_LAYOUT_HINT}")
    return root


def _info(name: str) -> DatasetInfo:
    try:
        return DATASETS[name]
    except KeyError:
        raise ValueError(f"unknown data set {name!r}; registered: {sorted(DATASETS)}") from None


_DIGEST_CACHE: dict[tuple[str, int, int], str] = {}  # (resolved path, size [B], mtime [ns]) -> SHA-256 hex digest


def _sha256(path: Path) -> str:
    """SHA-256 hex digest of a file, cached per (resolved path, size, mtime)."""
    resolved = path.resolve()
    st = resolved.stat()
    key = (str(resolved), st.st_size, st.st_mtime_ns)
    digest = _DIGEST_CACHE.get(key)
    if digest is None:
        h = hashlib.sha256()
        with open(resolved, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        digest = h.hexdigest()
        _DIGEST_CACHE[key] = digest
    return digest


#: the loader of each data set, named in the checksum error (``verify=False`` is an argument of the loaders only)
_LOADERS = {"phd_synthetic": "load_phd_synthetic", "victoria_park": "load_victoria_park", "mrclam7": "load_mrclam"}


def require(
    name: str | DatasetInfo,
    path: str | os.PathLike | None = None,
    verify: bool = True,
    *,
    files: tuple[str, ...] | None = None,
    allow_unpinned: bool = False,
) -> Path:
    """Check that a data set is in the data directory (and intact) and return its folder.

    Parameters
    ----------
    name : str, a key of :data:`DATASETS`, or a :class:`DatasetInfo` (e.g. from :func:`mrclam_info`)
    path : the data directory (default: ``SLAM_GYM_DATA``), see :func:`data_dir`
    verify : bool, compare each file's SHA-256 with the registry (cached per path, size and mtime)
    files : optional subset of the data set's files to check (default: all of them)
    allow_unpinned : read a data set without registered digests (its files cannot be verified); refused otherwise

    Returns
    -------
    Path, the data set's folder (``data_dir(path) / info.folder``)

    Raises
    ------
    ValueError
        ``name`` is not registered, ``files`` names a file that is not in the data set, or the data set is not
        pinned and ``allow_unpinned`` is False.
    DataNotFoundError
        The data directory or any of the files is missing; the message lists every missing file with its expected
        full path and the URL to download it from.
    DataCorruptError
        A file's digest differs; the message names each such file with the expected and actual digest.
    """
    info = name if isinstance(name, DatasetInfo) else _info(name)
    name = info.name
    if not info.pinned and not allow_unpinned:
        raise ValueError(f"data set {name!r} has no pinned digests in slam-gym, so its files cannot be verified: "
                         "read it only on purpose, with allow_unpinned=True (gym.make / --env-kwarg "
                         "allow_unpinned=true; the results record the setting)")
    wanted = info.files if files is None else tuple(files)
    unknown = [f for f in wanted if f not in info.files]
    if unknown:
        raise ValueError(f"{unknown} are not files of data set {name!r}; its files are {list(info.files)}")
    root = data_dir(path)
    folder = info.folder_in(root)
    missing = [info.file_in(root, f) for f in wanted if not info.file_in(root, f).is_file()]
    if missing:
        listing = "; ".join(f"{p.name} (expected at {p})" for p in missing)
        raise DataNotFoundError(
            f"data set {name!r}: {len(missing)} missing file(s): {listing}. "
            f"Download them from {info.where()} and place them in {folder}"
        )
    if verify and info.pinned:
        bad = []
        for f in wanted:
            p = info.file_in(root, f)
            actual = _sha256(p)
            if actual != info.sha256[f]:
                bad.append(f"{p} has SHA-256 {actual}, expected {info.sha256[f]}")
        if bad:
            raise DataCorruptError(
                f"data set {name!r}: {len(bad)} file(s) are corrupt or not the registered version: "
                + "; ".join(bad)
                + f". Re-download them from {info.where()} (to read them anyway, call the loader with verify=False: "
                f"slam_gym.datasets.{_LOADERS.get(name, 'load_...')}(..., verify=False); the envs always verify)"
            )
    return folder


# ---------------------------------------------------------------------------------------------------------------------
# Text tables
# ---------------------------------------------------------------------------------------------------------------------


def _data_lines(path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, text) of each data line: not blank, not a '#' comment."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.split("#", 1)[0].strip()
            if text:
                yield lineno, text


def _line_of_row(path: Path, row: int) -> int:
    """Line number of data row ``row`` (0-based) of a text table."""
    for i, (lineno, _) in enumerate(_data_lines(path)):
        if i == row:
            return lineno
    raise IndexError(row)  # pragma: no cover - callers pass a row that exists


def _first_bad_line(path: Path, ncols: int) -> str | None:
    """Description of the first data line that does not hold ``ncols`` finite numbers, or None."""
    for lineno, text in _data_lines(path):
        tokens = text.split()
        if len(tokens) != ncols:
            return f"line {lineno}: expected {ncols} columns, got {len(tokens)}: {text!r}"
        for col, token in enumerate(tokens, start=1):
            try:
                value = float(token)
            except ValueError:
                return f"line {lineno}, column {col}: {token!r} is not a number: {text!r}"
            if not np.isfinite(value):
                return f"line {lineno}, column {col}: {token!r} is not a finite number: {text!r}"
    return None


def _read_table(path: Path, ncols: int, min_rows: int | None = None) -> np.ndarray:
    """Whitespace-separated table of ``ncols`` finite numbers per row, '#' comments skipped; (rows, ncols) float64.

    Raises DataCorruptError naming the file and line of the first malformed row, or saying the file is truncated when
    it has fewer than ``min_rows`` rows.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" for an empty file: reported below
            table = np.loadtxt(path, dtype=np.float64, comments="#", ndmin=2)
        ok = table.shape[1] == ncols and bool(np.isfinite(table).all())
    except ValueError as exc:  # includes UnicodeDecodeError
        table, ok, cause = None, False, exc
    else:
        cause = None
    if table is not None and table.shape[0] == 0:
        raise DataCorruptError(f"{path}: no data rows: the file is empty or truncated; re-download it")
    if not ok:
        bad = _first_bad_line(path, ncols)
        if bad is None:  # pragma: no cover - loadtxt refused something the line scan accepts
            bad = f"cannot be parsed as {ncols} numeric columns ({cause})"
        raise DataCorruptError(f"{path}: malformed row, {bad}; re-download the file") from cause
    if min_rows is not None and table.shape[0] < min_rows:
        raise DataCorruptError(
            f"{path}: truncated: {table.shape[0]} data rows, expected {min_rows}; re-download the file"
        )
    return table


def _integer_column(path: Path, table: np.ndarray, col: int, what: str) -> np.ndarray:
    """Column ``col`` of a table as int64, refusing non-integral values with the line number."""
    values = table[:, col]
    bad = np.flatnonzero(values != np.round(values))
    if bad.size:
        line = _line_of_row(path, int(bad[0]))
        raise DataCorruptError(f"{path}: line {line}: {what} must be an integer, got {float(values[bad[0]])!r}")
    return values.astype(np.int64)


def _check_sorted(path: Path, times: np.ndarray) -> None:
    """Refuse a time column that goes backwards, naming the line."""
    back = np.flatnonzero(np.diff(times) < 0)
    if back.size:
        row = int(back[0]) + 1
        line = _line_of_row(path, row)
        raise DataCorruptError(
            f"{path}: line {line}: time {float(times[row])!r} [s] is earlier than the previous row's "
            f"{float(times[row - 1])!r}"
        )


# ---------------------------------------------------------------------------------------------------------------------
# Dataclass helpers
# ---------------------------------------------------------------------------------------------------------------------


def _freeze(obj, name: str, shape: tuple[int | None, ...], dtype=np.float64) -> np.ndarray:
    """Validate ``obj.<name>`` against ``shape`` (None: any length), store it as a read-only array of ``dtype``."""
    value = np.asarray(getattr(obj, name))
    cls = type(obj).__name__
    if value.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, value.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{cls}.{name} must have shape {want}, got {value.shape}")
    if np.issubdtype(dtype, np.integer) and value.size and not np.issubdtype(value.dtype, np.integer):
        raise ValueError(f"{cls}.{name} must be an integer array, got dtype {value.dtype}")
    value = np.array(value, dtype=dtype)  # a private copy
    if np.issubdtype(dtype, np.floating) and not np.isfinite(value).all():
        raise ValueError(f"{cls}.{name} must be finite")
    value.flags.writeable = False
    object.__setattr__(obj, name, value)
    return value


def _same_length(obj, *names: str) -> None:
    lengths = {n: len(getattr(obj, n)) for n in names}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{type(obj).__name__}: {', '.join(names)} must have the same length, got {lengths}")


# ---------------------------------------------------------------------------------------------------------------------
# PHD-SLAM 3.0 synthetic world
# ---------------------------------------------------------------------------------------------------------------------

PHD_SYNTHETIC_START_POSE = np.array([300.0, 400.0, np.deg2rad(-5.0)])  # [m, m, rad], as stated by the source
PHD_SYNTHETIC_START_POSE.flags.writeable = False


@dataclass(frozen=True, eq=False)
class PhdSyntheticWorld:
    """The world of the PHD-SLAM 3.0 synthetic benchmark (``Environment_SLAM.mat``).

    Attributes
    ----------
    landmark_ids : (160,) int, landmark ids (1..160)
    landmarks : (160, 2) landmark positions [m]; x in [306, 1199], y in [303, 1167]
    controls : (4000, 2) control inputs [v m/s, w rad/s], one per step of ``dt``
    start_pose : (3,) true start pose [x m, y m, heading rad] = [300, 400, -5 deg]
    dt : float, step length [s]

    The true path is not stored: it is the controls propagated from the start pose (see ``specs/phd-slam-3.md``).
    """

    landmark_ids: np.ndarray
    landmarks: np.ndarray
    controls: np.ndarray
    start_pose: np.ndarray
    dt: float = 1.0

    def __post_init__(self):
        _freeze(self, "landmark_ids", (None,), np.int64)
        _freeze(self, "landmarks", (None, 2))
        _freeze(self, "controls", (None, 2))
        _freeze(self, "start_pose", (3,))
        _same_length(self, "landmark_ids", "landmarks")
        if np.unique(self.landmark_ids).size != self.landmark_ids.size:
            raise ValueError("PhdSyntheticWorld.landmark_ids must be unique")
        if not self.dt > 0:
            raise ValueError(f"PhdSyntheticWorld.dt must be > 0 [s], got {self.dt!r}")


def _mat_variable(path: Path, mat: dict, name: str, shape: tuple[int, int]) -> np.ndarray:
    if name not in mat:
        found = sorted(k for k in mat if not k.startswith("__"))
        raise DataCorruptError(
            f"{path}: variable {name!r} is missing (found {found}): the file is truncated or not the "
            "registered version; re-download it"
        )
    value = np.asarray(mat[name], dtype=np.float64)
    if value.shape != shape:
        raise DataCorruptError(f"{path}: variable {name!r} has shape {value.shape}, expected {shape}; re-download it")
    if not np.isfinite(value).all():
        raise DataCorruptError(f"{path}: variable {name!r} has non-finite values; re-download it")
    return value


def load_phd_synthetic(path: str | os.PathLike | None = None, *, verify: bool = True) -> PhdSyntheticWorld:
    """Read the PHD-SLAM 3.0 synthetic world from ``<data dir>/phd_synthetic/Environment_SLAM.mat``.

    Parameters
    ----------
    path : the data directory (default: ``SLAM_GYM_DATA``)
    verify : bool, check the file's SHA-256 first (see :func:`require`)

    Raises
    ------
    DataNotFoundError, DataCorruptError
        Missing file; wrong checksum, unreadable or truncated file, missing variable, wrong shape, wrong start pose.
    """
    import scipy.io  # scipy is imported only by this reader

    file = require("phd_synthetic", path, verify) / "Environment_SLAM.mat"
    try:
        mat = scipy.io.loadmat(file)
    except Exception as exc:  # scipy raises ValueError, OSError, TypeError, zlib/struct errors on damaged files
        raise DataCorruptError(
            f"{file}: not a readable MATLAB file ({type(exc).__name__}: {exc}); it is truncated or damaged, "
            "re-download it"
        ) from exc
    lm = _mat_variable(file, mat, "Landmark_Groundtruth", (160, 5))
    controls = _mat_variable(file, mat, "Robot_Control", (2, 4000))
    truth = _mat_variable(file, mat, "Robot_Groundtruth", (3, 4000))
    if np.any(lm[:, 0] != np.round(lm[:, 0])) or np.unique(lm[:, 0]).size != lm.shape[0]:
        raise DataCorruptError(f"{file}: Landmark_Groundtruth column 1 must hold unique integer ids")
    start = truth[:, 0]
    if not np.allclose(start, PHD_SYNTHETIC_START_POSE, rtol=0.0, atol=1e-6):
        raise DataCorruptError(
            f"{file}: Robot_Groundtruth column 1 (the start pose) is {start.tolist()}, expected "
            f"[300, 400, -5 deg] = {PHD_SYNTHETIC_START_POSE.tolist()}; not the registered version"
        )
    return PhdSyntheticWorld(
        landmark_ids=lm[:, 0].astype(np.int64),
        landmarks=lm[:, 1:3],
        controls=controls.T,
        start_pose=start,
    )


# ---------------------------------------------------------------------------------------------------------------------
# Victoria Park
# ---------------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VictoriaParkVehicle:
    """Constants of the Victoria Park vehicle model (Ackermann, tracked at the laser).

    The field names match :class:`slam_gym.models.AckermannMotion`, so
    ``AckermannMotion(**dataclasses.asdict(VICTORIA_PARK_VEHICLE))`` builds the data set's motion model.
    The speed at the axle centre is ``v_c = v / (1 - tan(steering) * encoder_offset / wheelbase)``.
    """

    wheelbase: float = 2.83  # L [m]
    encoder_offset: float = 0.76  # H [m], lateral offset of the encoder wheel
    laser_a: float = 3.78  # a [m], laser forward of the rear axle
    laser_b: float = 0.50  # b [m], laser lateral offset

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value):
                raise ValueError(f"VictoriaParkVehicle.{f.name} must be finite [m], got {value!r}")
        if not self.wheelbase > 0:
            raise ValueError(f"VictoriaParkVehicle.wheelbase must be > 0 [m], got {self.wheelbase!r}")


VICTORIA_PARK_VEHICLE = VictoriaParkVehicle()


@dataclass(frozen=True, eq=False)
class VictoriaPark:
    """ACFR Victoria Park: tree detections per laser scan, speed/steering inputs and GPS. ``S`` scans, ``D``
    detections, ``I`` input samples, ``G`` GPS fixes; all times in seconds from the start of the log.

    Attributes
    ----------
    scan_times : (S,) time of each scan [s], strictly increasing
    scan_start : (S + 1,) int, scan ``k`` holds ``detections[scan_start[k]:scan_start[k + 1]]``
    detections : (D, 3) [range m, bearing rad, diameter m]; the bearing is in the VEHICLE frame (0 = straight ahead,
        counter-clockwise positive), i.e. the file's laser bearing (0..pi, pi/2 ahead) minus pi/2
    input_times : (I,) [s]
    inputs : (I, 2) [speed m/s (at the encoder), steering angle rad]
    gps_times : (G,) [s]
    gps : (G, 2) GPS position [x m, y m] in a local frame (start near the origin, heading along +x)
    vehicle : VictoriaParkVehicle, the model constants
    """

    scan_times: np.ndarray
    scan_start: np.ndarray
    detections: np.ndarray
    input_times: np.ndarray
    inputs: np.ndarray
    gps_times: np.ndarray
    gps: np.ndarray
    vehicle: VictoriaParkVehicle = VICTORIA_PARK_VEHICLE

    def __post_init__(self):
        _freeze(self, "scan_times", (None,))
        _freeze(self, "scan_start", (len(self.scan_times) + 1,), np.int64)
        _freeze(self, "detections", (None, 3))
        _freeze(self, "input_times", (None,))
        _freeze(self, "inputs", (None, 2))
        _freeze(self, "gps_times", (None,))
        _freeze(self, "gps", (None, 2))
        _same_length(self, "input_times", "inputs")
        _same_length(self, "gps_times", "gps")
        s = self.scan_start
        if s[0] != 0 or s[-1] != len(self.detections) or np.any(np.diff(s) < 0):
            raise ValueError(
                "VictoriaPark.scan_start must rise from 0 to len(detections) "
                f"= {len(self.detections)}, got {s[0]}..{s[-1]}"
            )

    @property
    def n_scans(self) -> int:
        """Number of scans S."""
        return len(self.scan_times)

    def scan(self, k: int) -> np.ndarray:
        """(n_k, 3) detections of scan ``k`` [range m, vehicle-frame bearing rad, diameter m] (a read-only view)."""
        if not -self.n_scans <= k < self.n_scans:
            raise IndexError(f"scan index {k} out of range for {self.n_scans} scans")
        k %= self.n_scans
        return self.detections[self.scan_start[k] : self.scan_start[k + 1]]


def load_victoria_park(path: str | os.PathLike | None = None, *, verify: bool = True) -> VictoriaPark:
    """Read Victoria Park from ``<data dir>/victoria_park/{measurements,inputs,gps}.dat``.

    Rows of ``measurements.dat`` with equal time form one scan; bearings are turned into the vehicle frame
    (laser bearing - pi/2).

    Parameters
    ----------
    path : the data directory (default: ``SLAM_GYM_DATA``)
    verify : bool, check the files' SHA-256 first (see :func:`require`)

    Raises
    ------
    DataNotFoundError, DataCorruptError
        Missing file; wrong checksum, malformed row (file and line named), truncated file, time going backwards.
    """
    info = DATASETS["victoria_park"]
    folder = require(info.name, path, verify)
    mfile, ifile, gfile = (folder / f for f in ("measurements.dat", "inputs.dat", "gps.dat"))
    meas = _read_table(mfile, 4, info.rows["measurements.dat"])
    inputs = _read_table(ifile, 3, info.rows["inputs.dat"])
    gps = _read_table(gfile, 3, info.rows["gps.dat"])
    for file, table in ((mfile, meas), (ifile, inputs), (gfile, gps)):
        _check_sorted(file, table[:, 0])
    t = meas[:, 0]
    starts = np.flatnonzero(np.diff(t) != 0) + 1
    scan_start = np.concatenate(([0], starts, [len(t)]))
    detections = meas[:, 1:4].copy()
    detections[:, 1] -= np.pi / 2  # laser frame (pi/2 ahead) -> vehicle frame (0 ahead)
    return VictoriaPark(
        scan_times=t[scan_start[:-1]],
        scan_start=scan_start,
        detections=detections,
        input_times=inputs[:, 0],
        inputs=inputs[:, 1:3],
        gps_times=gps[:, 0],
        gps=gps[:, 1:3],
    )


# ---------------------------------------------------------------------------------------------------------------------
# MRCLAM
# ---------------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MrclamRobot:
    """One robot of a UTIAS MRCLAM data set, with the landmark map and barcode table. ``T`` odometry samples,
    ``M`` detections, ``G`` ground-truth poses, ``L`` landmarks (15), ``B`` barcode entries (20: subjects 1-5 are the
    robots, 6-20 the landmarks). Times are Unix time [s], as in the files.

    Attributes
    ----------
    robot : int, robot number (1..5)
    dataset : int, MRCLAM data set number
    odometry_times : (T,) [s]
    odometry : (T, 2) logged velocity commands [v m/s, w rad/s]
    meas_times : (M,) [s]; several detections can share a time (one camera image)
    meas_barcodes : (M,) int, barcode read in each detection
    meas : (M, 2) [range m, bearing rad] (camera at the robot origin, counter-clockwise positive)
    meas_subjects : (M,) int, subject of each detection's barcode; 0 where the barcode is in no row of the barcode
        table (a misread). A subject 1..5 is another robot (a moving object), 6..20 a landmark.
    gt_times : (G,) [s]
    gt_poses : (G, 3) Vicon pose [x m, y m, heading rad]
    landmark_subjects : (L,) int, subject number of each landmark
    landmarks : (L, 2) Vicon landmark positions [m]
    landmark_std : (L, 2) their standard deviations [m]
    barcode_subjects : (B,) int, subject numbers of the barcode table
    barcodes : (B,) int, barcode of each subject
    """

    robot: int
    dataset: int
    odometry_times: np.ndarray
    odometry: np.ndarray
    meas_times: np.ndarray
    meas_barcodes: np.ndarray
    meas: np.ndarray
    meas_subjects: np.ndarray
    gt_times: np.ndarray
    gt_poses: np.ndarray
    landmark_subjects: np.ndarray
    landmarks: np.ndarray
    landmark_std: np.ndarray
    barcode_subjects: np.ndarray
    barcodes: np.ndarray

    def __post_init__(self):
        _freeze(self, "odometry_times", (None,))
        _freeze(self, "odometry", (None, 2))
        _freeze(self, "meas_times", (None,))
        _freeze(self, "meas_barcodes", (None,), np.int64)
        _freeze(self, "meas", (None, 2))
        _freeze(self, "meas_subjects", (None,), np.int64)
        _freeze(self, "gt_times", (None,))
        _freeze(self, "gt_poses", (None, 3))
        _freeze(self, "landmark_subjects", (None,), np.int64)
        _freeze(self, "landmarks", (None, 2))
        _freeze(self, "landmark_std", (None, 2))
        _freeze(self, "barcode_subjects", (None,), np.int64)
        _freeze(self, "barcodes", (None,), np.int64)
        _same_length(self, "odometry_times", "odometry")
        _same_length(self, "meas_times", "meas_barcodes", "meas", "meas_subjects")
        _same_length(self, "gt_times", "gt_poses")
        _same_length(self, "landmark_subjects", "landmarks", "landmark_std")
        _same_length(self, "barcode_subjects", "barcodes")
        for name in ("barcode_subjects", "barcodes", "landmark_subjects"):
            if np.unique(getattr(self, name)).size != len(getattr(self, name)):
                raise ValueError(f"MrclamRobot.{name} must be unique")
        if not np.isin(self.landmark_subjects, self.barcode_subjects).all():
            raise ValueError("MrclamRobot.landmark_subjects must all be in barcode_subjects")

    @property
    def barcode_to_subject(self) -> dict[int, int]:
        """Barcode number -> subject number (robots 1..5, landmarks 6..20)."""
        return dict(zip(self.barcodes.tolist(), self.barcode_subjects.tolist()))

    @property
    def robot_subjects(self) -> np.ndarray:
        """(R,) int, subjects of the barcode table that are robots (not landmarks)."""
        return self.barcode_subjects[~np.isin(self.barcode_subjects, self.landmark_subjects)]

    @property
    def meas_is_landmark(self) -> np.ndarray:
        """(M,) bool, the detection's barcode is a landmark's."""
        return np.isin(self.meas_subjects, self.landmark_subjects)

    @property
    def meas_is_robot(self) -> np.ndarray:
        """(M,) bool, the detection's barcode is another robot's (a moving object)."""
        return np.isin(self.meas_subjects, self.robot_subjects)

    @property
    def meas_is_unknown(self) -> np.ndarray:
        """(M,) bool, the detection's barcode is in no row of the barcode table (a misread)."""
        return self.meas_subjects == 0


def load_mrclam(
    robot: int, dataset: int = 7, path: str | os.PathLike | None = None, *, verify: bool = True,
    allow_unpinned: bool = False,
) -> MrclamRobot:
    """Read one robot of an MRCLAM data set from ``<data dir>/mrclam/MRCLAM_Dataset<dataset>/``.

    Parameters
    ----------
    robot : int, robot number, 1..5
    dataset : int, MRCLAM data set number 1..9 (:func:`mrclam_info`); 7 has pinned digests (:data:`MRCLAM_DATASETS`)
    path : the data directory (default: ``SLAM_GYM_DATA``)
    verify : bool, check the SHA-256 of the files read (the barcode table, the landmarks and this robot's three files)
    allow_unpinned : read a data set other than 7, whose files have no pinned digests (they are read unverified)

    Raises
    ------
    ValueError
        ``robot`` not in 1..5, ``dataset`` not in 1..9, or an unpinned data set without ``allow_unpinned``.
    DataNotFoundError, DataCorruptError
        Missing file; wrong checksum, malformed row (file and line named), truncated file, time going backwards,
        non-integer barcode or subject.
    """
    if isinstance(robot, bool) or not isinstance(robot, (int, np.integer)) or robot not in MRCLAM_ROBOTS:
        raise ValueError(f"robot must be an integer in {MRCLAM_ROBOTS.start}..{MRCLAM_ROBOTS.stop - 1}, got {robot!r}")
    info = mrclam_info(dataset)
    robot, dataset = int(robot), int(dataset)
    names = {
        "barcodes": "Barcodes.dat",
        "landmarks": "Landmark_Groundtruth.dat",
        "odometry": f"Robot{robot}_Odometry.dat",
        "meas": f"Robot{robot}_Measurement.dat",
        "gt": f"Robot{robot}_Groundtruth.dat",
    }
    folder = require(info, path, verify, files=tuple(names.values()), allow_unpinned=allow_unpinned)
    files = {key: folder / name for key, name in names.items()}
    ncols = {"barcodes": 2, "landmarks": 5, "odometry": 3, "meas": 4, "gt": 4}
    tables = {key: _read_table(files[key], ncols[key], info.rows.get(names[key])) for key in names}

    bc = tables["barcodes"]
    barcode_subjects = _integer_column(files["barcodes"], bc, 0, "the subject number")
    barcodes = _integer_column(files["barcodes"], bc, 1, "the barcode number")
    for values, what in ((barcode_subjects, "subject"), (barcodes, "barcode")):
        uniq, counts = np.unique(values, return_counts=True)
        if np.any(counts > 1):
            raise DataCorruptError(f"{files['barcodes']}: {what} {uniq[counts > 1].tolist()} listed more than once")
    lm = tables["landmarks"]
    landmark_subjects = _integer_column(files["landmarks"], lm, 0, "the subject number")
    unknown = np.setdiff1d(landmark_subjects, barcode_subjects)
    if unknown.size:
        raise DataCorruptError(f"{files['landmarks']}: subjects {unknown.tolist()} are not in {files['barcodes']}")

    for key in ("odometry", "meas", "gt"):
        _check_sorted(files[key], tables[key][:, 0])
    meas = tables["meas"]
    meas_barcodes = _integer_column(files["meas"], meas, 1, "the barcode number")
    order = np.argsort(barcodes)
    pos = np.clip(np.searchsorted(barcodes[order], meas_barcodes), 0, len(barcodes) - 1)
    hit = barcodes[order][pos] == meas_barcodes
    meas_subjects = np.where(hit, barcode_subjects[order][pos], 0)

    return MrclamRobot(
        robot=robot,
        dataset=dataset,
        odometry_times=tables["odometry"][:, 0],
        odometry=tables["odometry"][:, 1:3],
        meas_times=meas[:, 0],
        meas_barcodes=meas_barcodes,
        meas=meas[:, 2:4],
        meas_subjects=meas_subjects,
        gt_times=tables["gt"][:, 0],
        gt_poses=tables["gt"][:, 1:4],
        landmark_subjects=landmark_subjects,
        landmarks=lm[:, 1:3],
        landmark_std=lm[:, 3:5],
        barcode_subjects=barcode_subjects,
        barcodes=barcodes,
    )
