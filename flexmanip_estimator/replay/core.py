"""The replay's public names in one place (types, run, report live in their own modules)."""

from flexmanip_estimator.replay.bag import BagError, BagInfo, BagReader, role_topics
from flexmanip_estimator.replay.report import build_report, format_table, track_report
from flexmanip_estimator.replay.run import make_baseline, make_estimator, make_fit, run_replay
from flexmanip_estimator.replay.types import ReplayData, ReplayError, Series, Track

__all__ = ["BagError", "BagInfo", "BagReader", "ReplayData", "ReplayError", "Series", "Track", "build_report",
           "format_table", "make_baseline", "make_estimator", "make_fit", "role_topics", "run_replay", "track_report"]
