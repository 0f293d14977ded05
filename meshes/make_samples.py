"""Write the project's sample meshes and handle files into this folder.

Run ``python meshes/make_samples.py`` from the repository root; the output is deterministic, so a
re-run leaves git clean. What each sample is and what its handles do is described in
``igl_face/mesh/samples.py``, which holds the generators (an installed package writes the same files to
its cache on first use):

- ``bar.obj`` + ``bar-handles.json``: a 4 x 1 x 1 box surface, one end fixed (group 0), the other
  end (group 1) twisted 45 degrees and bent 20 degrees.
- ``plane.obj`` + ``plane-handles.json``: a flat patch, border fixed, centre pulled up.
- ``sphere.obj`` + ``sphere-handles.json``: an icosphere, bottom cap fixed, top cap moved.
- ``bumpy.obj`` + ``bumpy-handles.json``: a patch with bumps, border fixed, one bump dragged.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from igl_face.mesh.samples import write_samples  # noqa: E402


def main() -> None:
    for p in write_samples(HERE):
        print(f"wrote {p.relative_to(HERE.parent)} ({p.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
