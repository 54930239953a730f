"""Fleet screening: audit thousands of logs on Dask, one Parquet result per log, DuckDB queries,
ranking, fleet baselines and per-vehicle trends.

Pipeline (one obvious place for each step):

* :mod:`.discover` - files, folders and globs -> the logs to audit (format from the content);
* :mod:`.task` - the pure function a worker runs on one path (audit + vehicle identity), plain data out;
* :mod:`.identity` - which vehicle a log belongs to, its airframe, its UTC start;
* :mod:`.store` - the Parquet tables (one file per log per table, atomic), resume keys, DuckDB views;
* :mod:`.run` - the Dask run: bounded submission, timeouts, killed workers, the client as only writer;
* :mod:`.progress` - the progress bar / plain lines and the final summary;
* :mod:`.rank` - the documented flight score and its one-line reason;
* :mod:`.baselines` - robust per-airframe baselines, outlier flights and trends (fleet findings FLTxxx);
* :mod:`.page` - the self-contained ``index.html``.
"""
