"""Parquet/JSON outputs, safe replacement of earlier outputs, and readers for simulated or measured data.

  outputs   output checks, atomic writes, staging folders and swaps, repair of killed runs
  records   signatures, markers and the files they record, leftovers of killed runs
  locks     one run per output place (flock)
  durable   fsync, the atomic exchange of two folders, pids of temp names
  tables    the simulate tables: column builders, pyarrow tables, the simulate folder
  measured  readers of simulated or measured data for identify and fit

The simulate folder's tables are described in io.tables.

What rheobatch wrote carries a signature {"rheobatch": {"kind": ..., "version": ...}}: in
run.json (a simulation), spec.json (a sweep or accuracy study), rheobatch.json (a report or
a VTU export) or the key-value metadata of a single Parquet file (identify --out).
--overwrite replaces only such a target, and only when it holds nothing rheobatch did not
write; an empty folder or file may be replaced too.  New outputs are written beside the
target and swapped in when complete, with the user's umask.
"""
from __future__ import annotations

from .measured import (  # noqa: F401
    Observations,
    _check_fit_forces,
    _find,
    _integer_ids,
    _refuse_load_cell,
    _table_columns,
    forces_matrix,
    node_table,
    normal_column,
    read_fit_data,
    read_observations,
    read_scene_of,
    read_table,
    to_index,
)
from .durable import alive, exchange, fsync_dir, fsync_file, fsync_tree  # noqa: F401
from .locks import LOCK_NAME, locked  # noqa: F401
from .outputs import (  # noqa: F401
    _temp_file,
    _token,
    _writable_ancestor,
    atomic_dir,
    check_inputs,
    check_out_dir,
    check_out_file,
    holding,
    identities,
    is_cwd_or_parent,
    make_dir,
    make_staging,
    parquet_signature,
    remove_empty,
    resolve_out,
    swap_in,
    tidy,
    write_json_atomic,
    write_marker,
    write_parquet_atomic,
)
from .records import (  # noqa: F401
    FOLDER_KINDS,
    MANIFEST,
    MARKER_FILES,
    NESTED,
    RECORD_KEY,
    SIGNATURE,
    STAGING_MARKER,
    _version,
    file_record,
    folder_kind,
    foreign_entry,
    read_manifest,
    read_marker,
    record_files,
    remove_recorded,
    sha256_of,
    signature,
    versions,
)
from .tables import (  # noqa: F401
    DISP_COLUMNS,
    FORCE_COLUMNS,
    NODE_COLUMNS,
    arrow_table,
    column_units,
    displacements_columns,
    displacements_frame,
    forces_columns,
    forces_frame,
    nodes_columns,
    nodes_frame,
    read_output_table,
    read_run_json,
    write_simulation,
)
