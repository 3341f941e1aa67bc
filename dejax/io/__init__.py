"""Files: workspaces, trajectories and parameters on disk (HDF5 and JSON).

The I/O layer sits at the edge: it imports the numerics' data types, never
the other way round (a ``Workspace.save`` imports it when called). Every file
is written under ``NAME.partial`` and renamed when complete, so no command
leaves a half-written file under the requested name. The layouts are in
``docs/files.md``.
"""

from ._files import (
    FileError, atomic_h5, check_writable, finalize, json_finite, now_iso, params_of, params_of_json,
    partial_path, write_header,
)
from ._workspace import (
    EQUILIBRIA_FIELDS, H5Sink, append_rows, create_equilibria, load_workspace, merge_workspaces,
    save_workspace, stream_workspace, truncate_rows,
)
from ._experiment import DataFileError, read_experiment, write_experiment
from ._identify import ReportFileError, read_parameter_distribution, read_report, write_fit_params, write_report
from ._robustness import (
    TrajectoryPlan, read_controller, read_plan, read_robustness, write_controller, write_robustness,
)
from ._trajectory import read_input_plan, read_trajectory, write_batch, write_trajectory

read_workspace = load_workspace

__all__ = [
    "FileError", "atomic_h5", "check_writable", "finalize", "json_finite", "now_iso", "params_of",
    "params_of_json", "partial_path", "write_header", "EQUILIBRIA_FIELDS", "H5Sink", "append_rows",
    "create_equilibria", "load_workspace", "merge_workspaces", "save_workspace", "stream_workspace",
    "truncate_rows", "DataFileError", "read_experiment", "write_experiment", "ReportFileError",
    "read_parameter_distribution", "TrajectoryPlan", "read_controller", "read_plan", "read_robustness",
    "write_controller", "write_robustness", "read_report", "write_fit_params", "write_report", "read_input_plan", "read_trajectory", "write_batch", "write_trajectory", "read_workspace",
]
