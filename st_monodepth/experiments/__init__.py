"""What the experiment scripts in ``experiments/`` (tables, figures, the demo) share, kept
apart by concern:

* :mod:`.args` - the options every script takes (scale, data, runs and outputs, training) and
  the config they give;
* :mod:`.data` - the data a script runs on: the synthetic default dataset, or KITTI roots
  with monodepth2's split lists;
* :mod:`.runs` - training runs trained, resumed or reused under a hash of config and data;
* :mod:`.plan` - ``--dry-run``: the data checked against the split lists, the planned runs
  and their estimated time;
* :mod:`.scores` - Table I's Train Set Mean on our data, Table III on synthetic test drives;
* :mod:`.report` - Markdown reports, LaTeX cells, JSON and figures;
* :mod:`.paper_results` - the paper's published numbers, for the tables' reference rows.

The scripts import this package (``from st_monodepth import experiments as C``) and nothing
from each other.
"""
from .args import SCALE_DEFAULTS, SCALES, add_common_args, load_config, scale_default
from .data import (Data, default_synthetic, ensure_synthetic, file_digest, resolve_data,
                   synthetic_identity, synthetic_matches)
from .report import (Report, escaped_rows, finish, fmt_pm, latex_escape, machine_summary,
                     save_figure, setup_matplotlib, write_json, write_text)
from .runs import (RunProgress, TrainedRun, code_version, describe_config, existing_run,
                   first_step_staying_within, latest_checkpoint_step, main_run, model_runs,
                   run_dir_for,
                   run_hash, train_and_export, train_or_reuse, training_label,
                   training_seconds)
from .plan import PlannedRun, dry_run, planned_model_runs
from .scores import intrinsics_on_test_drives, train_mean_row

__all__ = ["SCALE_DEFAULTS", "SCALES", "add_common_args", "load_config", "scale_default",
           "Data", "default_synthetic", "ensure_synthetic", "file_digest", "resolve_data",
           "synthetic_identity", "synthetic_matches", "Report", "escaped_rows", "finish",
           "fmt_pm", "latex_escape", "machine_summary", "save_figure", "setup_matplotlib", "write_json",
           "write_text", "RunProgress", "TrainedRun", "code_version", "describe_config", "existing_run",
           "first_step_staying_within", "latest_checkpoint_step", "main_run", "model_runs",
           "run_dir_for",
           "run_hash", "train_and_export", "train_or_reuse", "training_label",
           "training_seconds", "intrinsics_on_test_drives",
           "train_mean_row", "PlannedRun", "dry_run", "planned_model_runs"]
