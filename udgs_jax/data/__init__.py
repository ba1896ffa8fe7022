"""Input data: TUM RGB-D sequences, Replica scenes, your own video / images; TUM-format trajectories."""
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
from udgs_jax.data.replica import (
    REPLICA_CAMERA,
    REPLICA_DEPTH_SCALE,
    REPLICA_SCENES,
    ReplicaSequence,
    open_replica,
    read_replica_trajectory,
    resolve_replica,
    write_replica_trajectory,
)
from udgs_jax.data.video import (
    ImageFolderSequence,
    Intrinsics,
    VideoSequence,
    fov_intrinsics,
    open_rgb,
    read_calibration,
)
from udgs_jax.data.dataset import dataset_kind, open_dataset

__all__ = [name for name in dir() if not name.startswith("_")]
