"""The session report: one self-contained HTML page (SVG figures inline), opened in any browser.

- :func:`build_report` ``(archive_dir, out_dir)`` for a session archive (``labstand report``,
  and the end of ``labstand run``);
- :func:`build_source_report` ``(source, out_dir)`` for any other FRF source (UFF/CSV/npz FRFs,
  time data): FRFs, stabilization chart, modal table, AutoMAC, mode shapes;
- :func:`build_frf_report` ``(estimate, out_dir, title)`` for FRFs reprocessed from external
  time data (e.g. :func:`labstand.signals.reprocess_time_data`).

Figures are SVG text (:mod:`labstand.report.plots`): the browser draws them, so the report needs no
display, no matplotlib, and costs milliseconds per figure.
"""

from labstand.modal_view import mac_matrix as mac
from labstand.modal_view import quadrature_shapes
from labstand.report.external import build_frf_report, build_source_report
from labstand.report.session_report import REPORT_FILE, build_report

__all__ = ["REPORT_FILE", "build_frf_report", "build_report", "build_source_report", "mac", "quadrature_shapes"]
