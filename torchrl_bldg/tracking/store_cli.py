"""``python -m torchrl_bldg.tracking.store_cli {where,check,init,repair} [URI]`` (:func:`.store.main`; a module
of its own so that ``-m`` does not re-import :mod:`.store`, which the package has already loaded)."""

import sys

from ..cli import run_main
from .store import main

if __name__ == "__main__":
    sys.exit(run_main(main))
