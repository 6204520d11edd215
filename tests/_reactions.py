"""What a fault test observed, for docs/reliability_results.md's fault table.

``observe(fault, text)`` appends one JSON line ``{"fault", "observed", "test"}`` to the
file named by ``$IBSMC_REACTIONS`` (nothing when it is unset, as in a plain suite run).
``python -m bench.fault_table --run`` sets it, runs the fault tests and renders the table
from what they observed (bench/fault_table.py names each fault, the expected reactions
and PX4's, cited). A test observes only after its assertions passed: a fault whose test
failed shows as "not observed".
"""

from __future__ import annotations

import json
import os


def observe(fault: str, observed: str) -> None:
    path = os.environ.get("IBSMC_REACTIONS")
    if not path:
        return
    test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps({"fault": fault, "observed": observed, "test": test}) + "\n")
