"""``python -m torchrl_bldg.tracking.store_cli {where,check,init,repair} [URI]`` — resolve, check,
create or repair the MLflow store (:mod:`.store`; a separate module so that ``-m`` does not
re-import :mod:`.store`, which the package has already loaded)."""

import sys

from .store import main

if __name__ == "__main__":
    sys.exit(main())
