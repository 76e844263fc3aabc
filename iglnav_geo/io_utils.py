"""Small I/O helpers: atomic writes (temporary name, then rename) so no half-written output is ever left."""
from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from pathlib import Path
from typing import Iterator, Union

PathLike = Union[str, "os.PathLike[str]"]


def current_umask() -> int:
    """The process umask, read without changing it where Linux reports it (``/proc/self/status``)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    old = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, only reached off Linux)
    os.umask(old)
    return old


def _final_mode(path: Path) -> int:
    """The mode ``open(path, "w")`` would leave: an existing file keeps its mode, a new one gets 0666 & ~umask."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        return 0o666 & ~current_umask()


def check_writable_file(path: PathLike) -> Path:
    """Refuse an output file name that cannot be written: it is a folder, or a parent is a file."""
    from iglnav_geo.errors import DataError

    path = Path(path)
    if path.is_dir():
        raise DataError("output is an existing folder", str(path), "a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise DataError("output's parent is a file, not a folder", str(parent), "a folder (or a new name)")
            break
    return path


@contextlib.contextmanager
def atomic_path(path: PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``, on error removed.

    The temporary name keeps the final suffix (so writers that dispatch on the extension, like OpenCV and Open3D,
    still work). The result has the mode a plain ``open()`` would give it (``mkstemp`` makes 0600 files).
    """
    path = check_writable_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _final_mode(path))
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def atomic_write_text(path: PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_json(path: PathLike, obj, indent: int = 2) -> None:
    atomic_write_text(path, json.dumps(obj, indent=indent, sort_keys=False, default=json_default) + "\n")


def json_default(o):
    """``json.dumps(default=...)`` for numpy arrays and scalars and paths."""
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_json(path: PathLike, what: str, expected: str = "a JSON object"):
    """Parse the JSON file ``path``; :class:`DataError` naming ``what`` when it is missing or not JSON."""
    from iglnav_geo.errors import DataError

    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} not found", str(p), expected)
    try:
        return json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"{what} is not valid JSON ({e})", str(p), "a JSON object") from None
