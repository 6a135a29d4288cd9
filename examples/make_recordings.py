"""Write the sample recordings of ``examples/recordings`` (what ``mdssb import`` reads).

Three short synthetic expert extractions from `mdssb.synthetic` (an incisor, a canine
and a molar, 6 s each at 100 Hz) as CSV files, and the ``metadata.csv`` that describes
them; the format is in docs/import.md. Run it again to get the same bytes::

    .venv/bin/python examples/make_recordings.py [FOLDER]
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from mdssb import synthetic

HEADER = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz", "fx", "fy", "fz", "tx", "ty", "tz")
#: (file, tooth, operator, specimen, seed); 6 s each, the shortest the study would keep.
RECORDINGS = (("incisor-11.csv", 11, "surgeon-a", "jaw-01", 1),
              ("canine-23.csv", 23, "surgeon-b", "jaw-03", 2),
              ("molar-36.csv", 36, "surgeon-a", "jaw-04", 3))
DURATION_S = 6.0


def _number(value: float) -> str:
    # Seven significant digits: micrometres, millinewtons; a rig's own resolution, and
    # files a tenth the size of repr's. The service normalises the rounded quaternions.
    return f"{value:.7g}"


def write(folder: Path) -> list[Path]:
    """The recordings and their metadata.csv, in ``folder``; the paths written."""
    folder.mkdir(parents=True, exist_ok=True)
    written, rows = [], []
    for name, tooth, operator, specimen, seed in RECORDINGS:
        e = synthetic.extraction(tooth, seed=seed, operator=operator, specimen=specimen,
                                 duration_s=DURATION_S)
        columns = np.column_stack([e.t - e.t[0], e.position, e.quaternion, e.force,
                                   e.torque])
        with (folder / name).open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(HEADER)
            w.writerows([_number(v) for v in row] for row in columns.tolist())
        frame = {key: [float(_number(v)) for v in e.tooth_frame[key]]
                 for key in ("position", "quaternion")}
        rows.append({"file": name, "tooth": tooth, "operator": operator,
                     "operator_level": "expert", "successful": "true",
                     "specimen": specimen, "notes": "synthetic (mdssb.synthetic)",
                     "tooth_frame": json.dumps(frame)})
        written.append(folder / name)
    with (folder / "metadata.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return [*written, folder / "metadata.csv"]


if __name__ == "__main__":
    here = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent / "recordings"
    for path in write(here):
        print(path)
