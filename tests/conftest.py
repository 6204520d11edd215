"""Set-up shared by the whole suite.

pymavlink's ``mavutil`` picks its dialect module (``pymavlink.dialects.v10`` or ``v20``)
from the ``MAVLINK20`` environment variable when it is first imported
(``mavutil.set_dialect``). The tests' mavutil clients speak MAVLink 2, as PX4 does, so the
test process sets it here, before any test module imports mavutil. The package itself
neither reads nor sets it: ``ibsmc_offboard.mavlink.codec`` imports
``pymavlink.dialects.v20.common`` directly.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
