"""``python -m labstand.live``: the live page's worker process (started by :class:`labstand.live.LivePage`)."""

import sys

from labstand.live.worker import main

sys.exit(main())
