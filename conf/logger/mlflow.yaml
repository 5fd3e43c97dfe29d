# MLflow (pip install -e ".[mlflow]"): one MLflow run per training stage, named <stage>_<experiment>, in the
# experiment `walt`; by default an SQLite store in the run folder (`mlflow ui --backend-store-uri <that>`),
# or your tracking server (logger.tracking_uri=http://...).
_target_: lightning.pytorch.loggers.MLFlowLogger
experiment_name: walt
tracking_uri: sqlite:///${paths.output_dir}/mlflow.db
log_model: false                # the stage store keeps the checkpoints
