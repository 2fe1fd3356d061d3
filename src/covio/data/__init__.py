"""Frames, sequences and the sources that produce them (see :mod:`covio.data.frame`)."""

from covio.data.frame import DataError, Frame, FrameList, Imu, Sequence, validate_intrinsics
from covio.data.gating import DistanceGate, GateDecision, gate_sequence, imu_distance_m
from covio.data.imu import ImuStream, read_imu_csv, split_imu_by_frames, write_imu_csv
from covio.data.iterate import iter_frames
from covio.data.kitti import KittiSequence, write_kitti_sequence
from covio.data.resize import crop_frame, crop_intrinsics, resize_frame, scale_intrinsics
from covio.data.sources import FORMATS, describe, detect_format, open_source
from covio.data.transforms import Cropped, Resized, Subset, bottom_crop, crop_to_aspect
from covio.data.undistort import Distortion, Undistorter

__all__ = [
    "FORMATS",
    "Cropped",
    "DataError",
    "DistanceGate",
    "Distortion",
    "Frame",
    "FrameList",
    "GateDecision",
    "Imu",
    "ImuStream",
    "KittiSequence",
    "Resized",
    "Sequence",
    "Subset",
    "Undistorter",
    "bottom_crop",
    "crop_frame",
    "crop_intrinsics",
    "crop_to_aspect",
    "describe",
    "detect_format",
    "gate_sequence",
    "imu_distance_m",
    "iter_frames",
    "open_source",
    "read_imu_csv",
    "resize_frame",
    "scale_intrinsics",
    "split_imu_by_frames",
    "validate_intrinsics",
    "write_imu_csv",
    "write_kitti_sequence",
]
