"""``ibsmc-fly`` on uvloop, for the bench only: ``python -m bench.uvloop_fly ARGS``.

The same ``ibsmc_offboard.cli.fly.main`` with uvloop's event-loop policy installed first,
so ``asyncio.run`` runs on libuv. Measured against the default loop by ``bench_peers``
(docs/performance.md): it did not win, so ``ibsmc-fly`` has no option for it.
"""

from __future__ import annotations

import sys

import uvloop

from ibsmc_offboard.cli.fly import main

if __name__ == "__main__":
    uvloop.install()
    sys.exit(main())
