"""``python -m covio.cli`` (e.g. ``torchrun --nproc_per_node 2 -m covio.cli pretrain ...``)."""

import sys

from covio.cli import main

sys.exit(main())
