"""ibsmc-offboard: the IB-SMC of Tsai et al. (Processes 2021) flown as a PX4 offboard controller.

Pure mathematics lives in ``frames``, ``geodesy``, ``params``, ``model``, ``control`` and
``trajectory``; I/O (MAVLink, files, the command line) lives above them.
"""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())
