"""Download and unpack TUM RGB-D sequences.

    python -m experiments.download --seq fr1_desk [--seq fr2_xyz ...] [--data DIR]

The data folder is ``--data``, else ``$UDGS_DATA``, else ``<repo>/data``. Archives come
from TUM's server (CC BY 3.0); an offline machine gets a clear error, not a traceback.
"""
from __future__ import annotations

import argparse
import sys
import tarfile
import urllib.error
import urllib.request
from pathlib import Path

from udgs_jax.data.tum import SEQUENCES, default_download_dir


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
    part = archive.with_suffix(".tgz.part")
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
            f"{data_dir} (giving {target}/rgb.txt), or point --data / UDGS_DATA at a folder that has it."
        ) from None
    part.rename(archive)
    with tarfile.open(archive) as t:
        t.extractall(data_dir, filter="data")
    archive.unlink()
    if not (target / "rgb.txt").is_file():
        raise SystemExit(f"{archive}: unpacked, but {target / 'rgb.txt'} is not there")
    print(f"{short}: {target}")
    return target


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seq", action="append", required=True, help="short name, e.g. fr1_desk (repeatable)")
    ap.add_argument("--data", default=None, help="data folder (default: $UDGS_DATA, else <repo>/data)")
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args(argv)
    data_dir = default_download_dir(args.data)
    for s in args.seq:
        download(s, data_dir, args.timeout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
