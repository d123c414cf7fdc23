"""Photogrammetry: video → frames → pycolmap SfM → statistics → aligned, metric training labels.

The thesis' pipeline starts from ~330 s of video of a room (15 sequences, 50 fps, every 5th frame
kept) and ends with pose labels from COLMAP. This package is that pipeline as steps that return
their outputs (the hloc habit), one module per stage:

* :mod:`~geoloss.photogrammetry.frames` — :func:`extract_frames`, :func:`prepare_images`: videos
  and image folders → one image root, a sub-folder per sequence;
* :mod:`~geoloss.photogrammetry.sfm` — :func:`run_sfm` / :func:`reconstruct` (cached): SIFT,
  matching, mapping with named presets (:data:`CONFS`, :func:`preset`);
* :mod:`~geoloss.photogrammetry.stats` — :class:`SfmStats`, the columns of ``tab:sfmresults``;
* :mod:`~geoloss.photogrammetry.align` — gravity, metric scale, the Sim(3) to ground truth,
  label accuracy;
* :mod:`~geoloss.photogrammetry.export` — a 7Scenes-layout training set, point clouds;
* :mod:`~geoloss.photogrammetry.known_poses` — :func:`structure_map` (cached): an SfM model of a
  pose-labelled image set, triangulated with the labelled poses held fixed;
* :mod:`~geoloss.photogrammetry.localize` — :class:`StructureLocalizer` (SIFT + PnP);
* :mod:`~geoloss.photogrammetry.cli` — ``geoloss sfm``.

It imports scenes, geometry, datasets (the 7Scenes writer) and models (the retrieval descriptor),
never the training, evaluation or chapter layers.
"""

from geoloss.errors import SfmError
from geoloss.photogrammetry.align import (
    accuracy_summary,
    align_to_ground_truth,
    camera_poses,
    fit_plane_ransac,
    gravity_alignment,
    gravity_from_points,
    label_accuracy,
    model_points,
    scale_from_camera_height,
    scale_from_distance,
)
from geoloss.photogrammetry.export import (
    dense_reconstruction,
    export_7scenes,
    export_point_cloud,
    export_training_set,
)
from geoloss.photogrammetry.frames import (
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    extract_frames,
    image_files,
    image_names,
    prepare_images,
    sequence_of,
    sharpness,
)
from geoloss.photogrammetry.known_poses import (
    MapOptions,
    dataset_camera,
    structure_map,
    triangulate_known_poses,
)
from geoloss.photogrammetry.localize import StructureLocalizer
from geoloss.photogrammetry.sfm import (
    CONFS,
    MAPPERS,
    MATCHERS,
    SfmOptions,
    global_descriptors,
    load_model,
    preset,
    reconstruct,
    retrieval_pairs,
    run_sfm,
    sequential_pairs,
    sift_keypoints,
)
from geoloss.photogrammetry.stats import SfmStats, database_statistics, model_statistics

__all__ = [
    "CONFS", "IMAGE_SUFFIXES", "MAPPERS", "MATCHERS", "MapOptions", "VIDEO_SUFFIXES", "SfmError", "SfmOptions",
    "SfmStats", "StructureLocalizer", "accuracy_summary", "align_to_ground_truth", "camera_poses",
    "database_statistics", "dataset_camera", "dense_reconstruction", "export_7scenes", "export_point_cloud",
    "export_training_set", "extract_frames", "fit_plane_ransac", "global_descriptors",
    "gravity_alignment", "gravity_from_points", "image_files", "image_names", "label_accuracy",
    "load_model", "model_points", "model_statistics", "prepare_images", "preset", "reconstruct",
    "retrieval_pairs", "run_sfm", "structure_map", "triangulate_known_poses", "scale_from_camera_height", "scale_from_distance",
    "sequence_of", "sequential_pairs", "sharpness", "sift_keypoints",
]
