"""Input data: TUM RGB-D sequences and TUM-format trajectories."""
from udgs_jax.data.trajectory import (
    Trajectory,
    TrajectoryError,
    read_tum_trajectory,
    rotmat_to_quat_xyzw_np,
    write_tum_trajectory,
)
from udgs_jax.data.tum import (
    CALIBRATIONS,
    DEPTH_SCALE,
    SEQUENCES,
    DataError,
    Frame,
    TumSequence,
    Undistorter,
    associate_nearest,
    calibration,
    data_search_path,
    default_download_dir,
    load_depth,
    load_rgb,
    open_sequence,
    read_file_list,
    resized_camera,
    resolve_sequence,
    sequence_family,
    shared_dir,
)

__all__ = [name for name in dir() if not name.startswith("_")]
