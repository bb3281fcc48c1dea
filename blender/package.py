"""Package the Blender extension: ``python blender/package.py`` -> ``dist/stylebrush-<v>.zip``.

The zip is what Blender's "Install from Disk" (Blender 4.2+) takes: ``blender_manifest.toml``
and the add-on's modules at its root. Plain Python (zipfile), no Blender needed.
"""

from __future__ import annotations

import re
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE / "stylebrush"


def version() -> str:
    m = re.search(r'^version\s*=\s*"([^"]+)"', (SRC / "blender_manifest.toml").read_text(), re.M)
    if not m:
        raise SystemExit(f"error: no version in {SRC / 'blender_manifest.toml'}")
    return m.group(1)


def build(dist: Path) -> Path:
    dist.mkdir(parents=True, exist_ok=True)
    out = dist / f"stylebrush-{version()}.zip"
    files = sorted(p for p in SRC.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                   and p.suffix not in (".pyc", ".pyo"))
    tmp = out.with_suffix(".zip.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in files:
            # Fixed timestamps: the same sources give the same zip.
            info = zipfile.ZipInfo(p.relative_to(SRC).as_posix(), date_time=(2024, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, p.read_bytes())
    tmp.replace(out)
    return out


if __name__ == "__main__":
    dist = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parent / "dist"
    print(build(dist))
