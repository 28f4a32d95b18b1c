"""``python -m descpp.cli`` (torchrun starts training processes this way)."""
import sys

from . import main

sys.exit(main())
