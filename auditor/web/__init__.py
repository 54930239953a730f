"""``ekf-audit serve``: the drag-in page and JSON API (``server``), the audit worker pool
(``pool``), the streaming upload (``upload``) and rerun's web viewer relayed from the same origin
(``viewer``). The result view itself is :mod:`auditor.report.html`."""
