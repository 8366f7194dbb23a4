"""Download and unpack the KITTI raw archives that split lists need.

    st-fetch-kitti --split SPLIT.txt [--split ...] --out RAW_ROOT \\
        [--archive-list kitti_archives_to_download.txt] [--dry-run] [--keep-archives] [--jpg]

The drives are read from the split files (monodepth2 format ``date/drive frame side``); each
needs its ``DRIVE_sync.zip`` and its date's ``DATE_calib.zip``. URLs follow the official
pattern, or, with ``--archive-list`` (one URL per line, as monodepth's
``kitti_archives_to_download.txt``), are taken from that list; drives it lacks are reported.
``--dry-run`` prints the URLs and their count without touching the network.

Archives unpack to ``RAW_ROOT/DATE/...`` exactly as KITTI ships them; a drive already
unpacked (both image folders present) is skipped, so the command can be re-run after an
interruption. ``--jpg`` converts the PNGs to quality-92 JPEGs, as monodepth2 trains on
(the readers accept either). Odometry split lines need the separate odometry benchmark
downloads; they are listed, not fetched.

The KITTI data are licensed CC BY-NC-SA 3.0 (http://www.cvlibs.net/datasets/kitti/).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import urllib.request
import zipfile
from pathlib import Path

from . import run_main

from ..data.kitti import read_split

BASE_URL = "https://s3.eu-central-1.amazonaws.com/avg-kitti/raw_data"
ODOMETRY_URLS = [
    "https://s3.eu-central-1.amazonaws.com/avg-kitti/data_odometry_color.zip",
    "https://s3.eu-central-1.amazonaws.com/avg-kitti/data_odometry_calib.zip",
    "https://s3.eu-central-1.amazonaws.com/avg-kitti/data_odometry_poses.zip",
]


def drive_url(drive: str) -> str:
    """``2011_09_26_drive_0001_sync`` -> its archive URL."""
    stem = drive[: -len("_sync")] if drive.endswith("_sync") else drive
    return f"{BASE_URL}/{stem}/{stem}_sync.zip"


def calib_url(date: str) -> str:
    return f"{BASE_URL}/{date}_calib.zip"


def needed_archives(split_files, archive_list=None) -> dict:
    """What the splits need: ``{'archives': [url...], 'drives': [(date, drive)...],
    'missing_from_list': [...], 'odometry': bool}``; calibration archives come first."""
    drives, odometry = set(), False
    for s in split_files:
        for e in read_split(s):
            if e.is_odometry:
                odometry = True
            else:
                drives.add((e.date, e.drive))
    drives = sorted(drives)
    wanted = [calib_url(d) for d in sorted({d for d, _ in drives})] + [drive_url(v) for _, v in drives]
    missing = []
    if archive_list is not None:
        listed = [ln.strip() for ln in Path(archive_list).read_text().splitlines() if ln.strip()]
        by_name = {u.rsplit("/", 1)[-1]: u for u in listed}
        urls = []
        for u in wanted:
            name = u.rsplit("/", 1)[-1]
            if name in by_name:
                urls.append(by_name[name])
            else:
                missing.append(u)
        wanted = urls
    return {"archives": wanted, "drives": drives, "missing_from_list": missing, "odometry": odometry}


def _already_unpacked(out: Path, url: str) -> bool:
    name = url.rsplit("/", 1)[-1][: -len(".zip")]
    if name.endswith("_calib"):
        return (out / name[: -len("_calib")] / "calib_cam_to_cam.txt").is_file()
    date = name[:10]
    d = out / date / name
    return (d / "image_02" / "data").is_dir() and (d / "image_03" / "data").is_dir()


def _download(url: str, dest: Path) -> None:
    part = dest.with_suffix(dest.suffix + ".part")
    with urllib.request.urlopen(url) as r, open(part, "wb") as f:
        total = int(r.headers.get("Content-Length") or 0)
        shutil.copyfileobj(r, f, length=1 << 20)
    if total and part.stat().st_size != total:
        raise RuntimeError(f"{url}: got {part.stat().st_size} of {total} bytes")
    part.replace(dest)


def _to_jpg(folder: Path, quality: int = 92) -> int:
    import cv2
    n = 0
    for png in folder.rglob("image_0[23]/data/*.png"):
        img = cv2.imread(str(png), cv2.IMREAD_COLOR)
        if img is None:
            raise RuntimeError(f"cannot read {png}")
        cv2.imwrite(str(png.with_suffix(".jpg")), img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        png.unlink()
        n += 1
    return n


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--split", action="append", required=True, help="split list (repeatable)")
    p.add_argument("--out", default="kitti_raw", help="raw root to unpack into")
    p.add_argument("--archive-list", help="restrict to the URLs of this list (one per line)")
    p.add_argument("--dry-run", action="store_true", help="list the archives, download nothing")
    p.add_argument("--json", action="store_true", help="dry run: print JSON instead of text")
    p.add_argument("--keep-archives", action="store_true", help="keep the .zip files")
    p.add_argument("--jpg", action="store_true", help="convert PNGs to JPEG quality 92 after unpacking")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    need = needed_archives(args.split, args.archive_list)
    if args.dry_run:
        if args.json:
            print(json.dumps({"count": len(need["archives"]), "archives": need["archives"],
                              "missing_from_list": need["missing_from_list"],
                              "odometry": ODOMETRY_URLS if need["odometry"] else []}, indent=1))
        else:
            for u in need["archives"]:
                print(u)
            print(f"# {len(need['archives'])} archives for {len(need['drives'])} drives")
            for u in need["missing_from_list"]:
                print(f"# not in the archive list: {u}")
            if need["odometry"]:
                print("# odometry lines: download " + " ".join(ODOMETRY_URLS))
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if need["missing_from_list"]:
        print(f"warning: {len(need['missing_from_list'])} archives are not in the list and are "
              "skipped: " + ", ".join(need["missing_from_list"]), file=sys.stderr)
    for i, url in enumerate(need["archives"], 1):
        name = url.rsplit("/", 1)[-1]
        if _already_unpacked(out, url):
            print(f"[{i}/{len(need['archives'])}] {name}: already unpacked")
            continue
        archive = out / name
        if not archive.exists():
            print(f"[{i}/{len(need['archives'])}] downloading {url}", flush=True)
            _download(url, archive)
        with zipfile.ZipFile(archive) as z:
            z.extractall(out)
        if args.jpg and not name.endswith("_calib.zip"):
            _to_jpg(out / name[:10] / name[: -len(".zip")])
        if not args.keep_archives:
            archive.unlink()
    if need["odometry"]:
        print("note: odometry split lines need " + " ".join(ODOMETRY_URLS))
    return 0


if __name__ == "__main__":
    run_main(main)
