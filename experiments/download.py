"""Download and unpack TUM RGB-D sequences, or the Replica archive of NICE-SLAM.

    python -m experiments.download --seq fr1_desk [--seq fr2_xyz ...] [--data DIR]
    python -m experiments.download --dataset replica [--data DIR]

The data folder is ``--data``, else ``$UDGS_DATA``, else ``<repo>/data``. TUM archives come
from TUM's server (CC BY 3.0), one per sequence. Replica comes as one zip (about 12 GB, the
eight scenes room0-2 and office0-4 rendered by iMAP/NICE-SLAM from the Replica dataset,
whose own licence applies) from ETH's server, unpacked to ``<data>/Replica/<scene>``. An
offline machine gets a clear error, not a traceback.
"""
from __future__ import annotations

import argparse
import sys
import tarfile
import urllib.error
import urllib.request
import zipfile
from pathlib import Path

from udgs_jax.data.replica import REPLICA_ARCHIVE_FOLDER, REPLICA_SCENES, REPLICA_URL, is_replica_folder
from udgs_jax.data.tum import SEQUENCES, default_download_dir


def _fetch(url: str, archive: Path, short: str, expect: Path, data_dir: Path, timeout: float) -> None:
    """Stream ``url`` to ``archive`` (through a ``.part`` file, so that an interrupted
    download is never taken for a whole one). ``expect``: the file that unpacking gives,
    for the offline message."""
    part = archive.with_name(archive.name + ".part")
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r, open(part, "wb") as f:
            total = int(r.headers.get("Content-Length") or 0)
            done = 0
            while chunk := r.read(1 << 20):
                f.write(chunk)
                done += len(chunk)
                if total:
                    print(f"\r{short}: {done / 2**20:.0f} / {total / 2**20:.0f} MiB", end="", file=sys.stderr)
        print(file=sys.stderr)
    except (urllib.error.URLError, OSError, TimeoutError) as e:
        part.unlink(missing_ok=True)
        raise SystemExit(
            f"cannot download {short} from {url}: {getattr(e, 'reason', e)}.\n"
            "This machine seems to be offline. Download the archive elsewhere, unpack it into "
            f"{data_dir} (giving {expect}), or point --data / UDGS_DATA at a folder that has it."
        ) from None
    part.rename(archive)


def download(short: str, data_dir: Path, timeout: float = 30.0) -> Path:
    """Fetch ``short``'s archive into ``data_dir`` and unpack it; returns the folder."""
    if short not in SEQUENCES:
        raise SystemExit(f"unknown sequence {short!r}; known: {', '.join(sorted(SEQUENCES))}")
    folder, url = SEQUENCES[short]
    target = data_dir / folder
    if (target / "rgb.txt").is_file():
        print(f"{short}: already at {target}")
        return target
    data_dir.mkdir(parents=True, exist_ok=True)
    archive = data_dir / (folder + ".tgz")
    _fetch(url, archive, short, target / "rgb.txt", data_dir, timeout)
    with tarfile.open(archive) as t:
        t.extractall(data_dir, filter="data")
    archive.unlink()
    if not (target / "rgb.txt").is_file():
        raise SystemExit(f"{archive}: unpacked, but {target / 'rgb.txt'} is not there")
    print(f"{short}: {target}")
    return target


def download_replica(data_dir: Path, timeout: float = 30.0) -> Path:
    """Fetch NICE-SLAM's Replica.zip into ``data_dir`` and unpack it to
    ``data_dir/Replica/<scene>``; returns ``data_dir/Replica``."""
    target = data_dir / REPLICA_ARCHIVE_FOLDER
    if all(is_replica_folder(target / s) for s in REPLICA_SCENES):
        print(f"replica: already at {target}")
        return target
    data_dir.mkdir(parents=True, exist_ok=True)
    archive = data_dir / "Replica.zip"
    if not archive.is_file():
        _fetch(REPLICA_URL, archive, "replica", target / "room0" / "traj.txt", data_dir, timeout)
    try:
        with zipfile.ZipFile(archive) as z:
            for info in z.infolist():  # no absolute paths or '..' out of data_dir
                dest = (data_dir / info.filename).resolve()
                if not dest.is_relative_to(data_dir.resolve()):
                    raise SystemExit(f"{archive}: member {info.filename!r} would unpack outside {data_dir}")
            z.extractall(data_dir)
    except zipfile.BadZipFile as e:
        raise SystemExit(f"{archive}: not a complete zip ({e}); delete it and download again") from None
    archive.unlink()
    missing = [s for s in REPLICA_SCENES if not is_replica_folder(target / s)]
    if missing:
        raise SystemExit(f"{archive}: unpacked, but {', '.join(missing)} are not in {target} (traj.txt + results/)")
    print(f"replica: {target} ({', '.join(REPLICA_SCENES)})")
    return target


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seq", action="append", default=[], help="TUM short name, e.g. fr1_desk (repeatable)")
    ap.add_argument("--dataset", choices=["tum", "replica"], default="tum",
                    help="tum: the --seq sequences; replica: the whole NICE-SLAM Replica archive (~12 GB)")
    ap.add_argument("--data", default=None, help="data folder (default: $UDGS_DATA, else <repo>/data)")
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args(argv)
    data_dir = default_download_dir(args.data)
    if args.dataset == "replica":
        download_replica(data_dir, args.timeout)
        return 0
    if not args.seq:
        ap.error("give --seq NAME (TUM) or --dataset replica")
    for s in args.seq:
        download(s, data_dir, args.timeout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
