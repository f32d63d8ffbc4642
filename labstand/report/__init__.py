"""The session report: a self-contained HTML page with PNG figures, opened in any browser.

- :func:`build_report` ``(archive_dir, out_dir)`` for a session archive (``labstand report``,
  and the end of ``labstand run``);
- :func:`build_frf_report` ``(estimate, out_dir, title)`` for FRFs reprocessed from external
  time data (e.g. :func:`labstand.signals.reprocess_time_data`).

Figures are drawn on matplotlib's Agg canvas directly (never pyplot), so the report needs no
display and leaves the caller's backend alone.
"""

from labstand.report.external import build_frf_report
from labstand.report.modal import mac, quadrature_shapes
from labstand.report.session_report import REPORT_FILE, build_report

__all__ = ["REPORT_FILE", "build_frf_report", "build_report", "mac", "quadrature_shapes"]
