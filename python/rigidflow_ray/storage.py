"""Storage access through fsspec: local or shared paths and object-store URLs (``s3://``).

Every path the package handles is a URL string: a plain path (local or a shared mount,
made absolute) or ``PROTOCOL://...``. Outputs are published atomically:

* local/shared: copied (or renamed, on the same file system) to ``OUT.tmp-HOST-PID-RAND``
  in the output's own folder, flushed, then ``os.replace``d onto ``OUT``; a killed task
  leaves at most a ``*.tmp-*`` file, which never ends in ``.mcap`` and is removed by the
  next run;
* object stores: uploaded straight to the final key, because an object appears only once
  its upload (single PUT or multipart) has completed; a killed upload leaves no object
  (an unfinished multipart upload is invisible; a bucket lifecycle rule
  ``AbortIncompleteMultipartUpload`` reclaims its parts).
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import shutil
import socket
from typing import Any, Dict, Optional, Tuple

import fsspec

#: Marker in the name of a local output still being written.
TMP_MARK = ".tmp-"


def is_remote(url: str) -> bool:
    """Whether ``url`` names an object store or other non-local file system."""
    if "://" not in url:
        return False
    return not url.startswith("file://")


def local_path(url: str) -> str:
    """The absolute local path of a non-remote ``url``."""
    if url.startswith("file://"):
        url = url[len("file://") :]
    return os.path.abspath(os.path.expanduser(url))


def protocol(url: str) -> str:
    """``s3``, ``gs``, ... for remote URLs, ``file`` otherwise."""
    return url.split("://", 1)[0] if is_remote(url) else "file"


def storage_options(url: str, s3_endpoint: Optional[str]) -> Dict[str, Any]:
    """fsspec options for ``url``: the S3 endpoint for ``s3://`` when one is given."""
    if protocol(url) in ("s3", "s3a") and s3_endpoint:
        return {"endpoint_url": s3_endpoint}
    return {}


def filesystem(url: str, s3_endpoint: Optional[str] = None) -> Tuple[Any, str]:
    """The fsspec file system of ``url`` and the path within it."""
    if not is_remote(url):
        return fsspec.filesystem("file"), local_path(url)
    try:
        return fsspec.core.url_to_fs(url, **storage_options(url, s3_endpoint))
    except (ImportError, ValueError) as e:
        from rigidflow_ray import UserError

        raise UserError(f"{url}: {e} (for s3:// install rigidflow-ray[s3], i.e. s3fs)") from e


def unstrip(url_like: str, fs_path: str) -> str:
    """The URL of ``fs_path`` (a path as ``fs.glob`` returns it) in ``url_like``'s file system."""
    if not is_remote(url_like):
        return fs_path
    return f"{protocol(url_like)}://{fs_path}"


def join(base: str, rel: str) -> str:
    """``base/rel`` for a URL or a local path (``rel`` uses ``/``)."""
    if not is_remote(base):
        return os.path.join(local_path(base), *rel.split("/"))
    return base.rstrip("/") + "/" + rel


def fingerprint(info: Dict[str, Any]) -> str:
    """What tells a changed input from the same one without reading it: the object's
    ETag (object stores) or the modification time (files), with the size."""
    tag = info.get("ETag") or info.get("etag") or info.get("md5Hash")
    if tag is None:
        tag = info.get("mtime") or info.get("LastModified") or info.get("updated") or ""
    return f"{info.get('size')}:{str(tag).strip(chr(34))}"


def _host() -> str:
    """This host's short name (no ``@``)."""
    return (socket.gethostname().split(".")[0] or "host").replace("@", "_")


def unique_suffix() -> str:
    """``HOST-PID-RAND``: one name no other attempt of any task uses."""
    return f"{_host()}-{os.getpid()}-{secrets.token_hex(3)}"


#: A temporary name made by :func:`publish` or :func:`write_bytes`.
TMP_RE = re.compile(r"\.tmp-[^/]+-[0-9]+-[0-9a-f]{6}$")


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def remove_stale_temps(dest: str) -> int:
    """Removes ``DEST.tmp-*`` files left by killed attempts of a local output; their count."""
    folder, name = os.path.split(dest)
    removed = 0
    try:
        entries = os.listdir(folder)
    except FileNotFoundError:
        return 0
    for entry in entries:
        if entry.startswith(name + TMP_MARK):
            try:
                os.remove(os.path.join(folder, entry))
                removed += 1
            except FileNotFoundError:
                pass
    return removed


def publish(src: str, dest_url: str, s3_endpoint: Optional[str] = None, move: bool = True) -> None:
    """Puts the local file ``src`` at ``dest_url`` so that it appears whole or not at all.

    Local/shared: ``DEST.tmp-HOST-PID-RAND`` in the destination folder (a rename from
    ``src`` when ``move`` and on the same file system, else a copy), fsync, ``os.replace``.
    Remote: one upload to the final key (objects appear atomically).
    """
    if is_remote(dest_url):
        fs, path = filesystem(dest_url, s3_endpoint)
        fs.put_file(src, path)
        return
    dest = local_path(dest_url)
    folder = os.path.dirname(dest)
    os.makedirs(folder, exist_ok=True)
    tmp = f"{dest}{TMP_MARK}{unique_suffix()}"
    try:
        moved = False
        if move:
            try:
                os.rename(src, tmp)
                moved = True
            except OSError as e:
                if e.errno != errno.EXDEV:
                    raise
        if not moved:
            shutil.copyfile(src, tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, dest)
    except BaseException:
        try:
            os.remove(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(folder)


def write_bytes(url: str, data: bytes, s3_endpoint: Optional[str] = None) -> None:
    """Writes a small file (sidecar, report) atomically, as :func:`publish` does."""
    if is_remote(url):
        fs, path = filesystem(url, s3_endpoint)
        fs.pipe_file(path, data)
        return
    dest = local_path(url)
    os.makedirs(os.path.dirname(dest), exist_ok=True)
    tmp = f"{dest}{TMP_MARK}{unique_suffix()}"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, dest)


def read_bytes(url: str, s3_endpoint: Optional[str] = None) -> Optional[bytes]:
    """The content of a small file, or ``None`` when there is none."""
    try:
        if is_remote(url):
            fs, path = filesystem(url, s3_endpoint)
            return fs.cat_file(path)
        with open(local_path(url), "rb") as f:
            return f.read()
    except (FileNotFoundError, IsADirectoryError):
        return None


def remove(url: str, s3_endpoint: Optional[str] = None) -> None:
    """Removes a file or object if it exists."""
    try:
        if is_remote(url):
            fs, path = filesystem(url, s3_endpoint)
            if fs.exists(path):
                fs.rm_file(path)
        else:
            os.remove(local_path(url))
    except FileNotFoundError:
        pass


def info(url: str, s3_endpoint: Optional[str] = None) -> Optional[Dict[str, Any]]:
    """fsspec's ``info`` of a file (``size``, ``mtime``/``ETag``...), ``None`` if missing."""
    fs, path = filesystem(url, s3_endpoint)
    try:
        i = fs.info(path)
    except FileNotFoundError:
        return None
    if i.get("type") not in (None, "file"):
        return None
    return i


def scratch_root(given: Optional[str] = None) -> str:
    """The node's scratch folder: ``given``, else ``$RIGIDFLOW_RAY_SCRATCH``, else the temp dir."""
    import tempfile

    root = given or os.environ.get("RIGIDFLOW_RAY_SCRATCH") or tempfile.gettempdir()
    os.makedirs(root, exist_ok=True)
    return root


SCRATCH_PREFIX = "rigidflow-ray-"


def make_scratch(root: str) -> str:
    """A fresh folder ``ROOT/rigidflow-ray-PID@HOST-RAND`` for one attempt of one task."""
    import tempfile

    return tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}@{_host()}-", dir=root)


def clean_dead_scratch(root: str) -> int:
    """Removes scratch folders of attempts whose process is gone (killed tasks); their count.

    Folders are named by the PID and host that made them, so only this host's folders
    of processes no longer alive are taken (a scratch root shared by hosts is safe).
    """
    removed = 0
    try:
        entries = os.listdir(root)
    except FileNotFoundError:
        return 0
    for entry in entries:
        if not entry.startswith(SCRATCH_PREFIX):
            continue
        pid_text, _, rest = entry[len(SCRATCH_PREFIX) :].partition("@")
        if not pid_text.isdigit() or rest[: rest.rfind("-")] != _host():
            continue
        pid = int(pid_text)
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # alive (or not ours to judge)
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        shutil.rmtree(os.path.join(root, entry), ignore_errors=True)
        removed += 1
    return removed


def clean_stale_temps_under(out_root: str) -> int:
    """Removes every temporary file (``*.tmp-HOST-PID-RAND``) under a local output root,
    left by attempts killed before their rename; their count. Object stores have none."""
    if is_remote(out_root):
        return 0
    removed = 0
    for folder, _, files in os.walk(local_path(out_root)):
        for name in files:
            if TMP_RE.search(name):
                try:
                    os.remove(os.path.join(folder, name))
                    removed += 1
                except FileNotFoundError:
                    pass
    return removed
