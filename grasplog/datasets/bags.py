"""ROS bags in and out of grasplog sessions, through rosbags.

``import_bag`` reads any bag rosbags opens (ROS 1 ``.bag``, rosbag2 with sqlite3 or mcap
storage) into a session, mapping what grasplog knows to its topics and copying the rest
through with its definitions (:mod:`~grasplog.datasets.bag_import`,
:mod:`~grasplog.datasets.bag_mapping`). ``export_session`` writes a session as a
rosbag2 (mcap or sqlite3 storage) or a ROS 1 bag (:mod:`~grasplog.datasets.bag_export`).
"""

from __future__ import annotations

from grasplog.datasets.bag_export import BAG_FORMATS, BagFormat, ExportReport, TopicExport, export_session
from grasplog.datasets.bag_import import ImportReport, SourceFormat, TopicImport, import_bag
from grasplog.datasets.bag_mapping import (
    RENAME_PREFIX,
    BagTopic,
    TopicPlan,
    UnmappedPolicy,
    default_destination,
    plan_topics,
)

__all__ = [
    "BAG_FORMATS",
    "RENAME_PREFIX",
    "BagFormat",
    "BagTopic",
    "ExportReport",
    "ImportReport",
    "SourceFormat",
    "TopicExport",
    "TopicImport",
    "TopicPlan",
    "UnmappedPolicy",
    "default_destination",
    "export_session",
    "import_bag",
    "plan_topics",
]
