"""Reports of a solved trajectory: summary.json and trajectory.csv (:mod:`.summary`),
plain-language verdicts (:mod:`.verdict`) and animation files (:mod:`.animation`).
Figures live in :mod:`jrider.plotting`."""
from jrider.report.animation import has_ffmpeg, write_animations
from jrider.report.summary import (
                                   SUMMARY_KEYS,
                                   build_summary,
                                   cost_terms,
                                   dense_report,
                                   frame_times,
                                   limits_summary,
                                   trajectory_columns,
                                   trajectory_table,
                                   write_json,
                                   write_trajectory_csv,
)
from jrider.report.verdict import infeasibility_paragraph, is_feasible, limit_findings, stop_verdict, trot_verdict

__all__ = ["SUMMARY_KEYS", "build_summary", "cost_terms", "dense_report", "frame_times", "limits_summary",
           "trajectory_columns", "trajectory_table", "write_json", "write_trajectory_csv",
           "infeasibility_paragraph", "is_feasible", "limit_findings", "stop_verdict", "trot_verdict",
           "has_ffmpeg", "write_animations"]
