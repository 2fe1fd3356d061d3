"""DepthNet and PoseNet (Monodepth2 architecture), their configuration and checkpoints."""

from covio.models.bundle import DepthOutputs, ModelConfig, Networks
from covio.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from covio.models.depth import DepthDecoder, DepthNet, disp_to_depth
from covio.models.encoder import BACKBONES, ResnetEncoder, encoder_channels
from covio.models.pose import PoseDecoder, PoseNet

__all__ = [
    "BACKBONES",
    "CheckpointError",
    "DepthDecoder",
    "DepthNet",
    "DepthOutputs",
    "ModelConfig",
    "Networks",
    "PoseDecoder",
    "PoseNet",
    "ResnetEncoder",
    "disp_to_depth",
    "encoder_channels",
    "load_checkpoint",
    "save_checkpoint",
]
