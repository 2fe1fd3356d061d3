"""What covio gives back to the robotics ecosystem: networks as ONNX, runs as ROS 2 bags.

* :mod:`covio.export.onnx`: DepthNet and PoseNet as ONNX files (dynamic batch, metadata and a
  sidecar JSON), checked against PyTorch, and run with ONNX Runtime (:class:`OnnxNetworks`).
* :mod:`covio.export.ros2bag`: a run directory's sequences as ROS 2 bags (odometry, tf,
  ground truth, depth) that ``evo_traj bag2`` and ``ros2 bag play`` read.

Both import their heavy dependencies (torch, onnx, onnxruntime, rosbags) where they are used.
"""

from covio.export.ros2bag import BagSummary, ExportError, export_ros2bag, write_sequence_bag

__all__ = ["BagSummary", "ExportError", "export_ros2bag", "write_sequence_bag"]
