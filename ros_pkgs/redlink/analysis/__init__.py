"""Analysis of recorded runs: bag loading (no ROS needed), metrics, plots, reports.

Bag loading lives in :mod:`redlink.analysis.bag`; its main entry points are re-exported
here. Importing this package imports neither rclpy nor rosbags/mcap (those load on
first use).
"""

from .bag import (
    BagError,
    BagTruncatedWarning,
    bag_summary,
    read_bag,
    read_bag_mcap,
)

__all__ = ["BagError", "BagTruncatedWarning", "bag_summary", "read_bag", "read_bag_mcap"]
