"""Control: the IB-SMC laws (docs/math.md §4-5), allocation (§3), the attitude-reference
differentiator, and PX4's P-PID cascade (``ppid``, the baseline).

Import the submodules directly (``from ibsmc_offboard.control.ibsmc import ...``); this
package file stays empty of imports so that each part loads on its own.
"""
