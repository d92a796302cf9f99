# Metrics as CSV files under the job's folder (<output_dir>/csv/version_0/metrics.csv), no MLflow:
# figures, tables and the model stay on disk only. Template-style mapping: logger.csv.*.
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: 0
