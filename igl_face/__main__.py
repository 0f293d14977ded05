"""``python -m igl_face`` runs the ``igl-face`` command."""

import sys

from igl_face.cli import main

sys.exit(main())
