"""Networks: depth net (ResNet + Monodepth2 decoder), FlowNet-S pose encoder (and its expanding
part, for flow pretraining), ConvLSTM, memory, and the pair / recurrent pose nets. Weight files
are read with ``weights_only=True`` only."""

from ltmvo.nn.convlstm import ConvLSTMCell
from ltmvo.nn.depth_net import DepthDecoder, DepthNet, build_depth_net, disp_to_depth
from ltmvo.nn.flownet import FlowNetSEncoder, load_flownet_weights
from ltmvo.nn.flownet_decoder import FlowNetS, FlowNetSDecoder, load_flownets_weights
from ltmvo.nn.memory import MemoryBuffer, memory_readout
from ltmvo.nn.pose_net import PairPoseNet, RecurrentPoseNet, build_pose_net
from ltmvo.nn.recurrent_layers import FirstLayer, SecondLayer, SecondLayerInputs, SecondLayerState
from ltmvo.nn.resnet import ResNetEncoder, load_torchvision_weights
from ltmvo.nn.weights import WeightsError

__all__ = [
    "ConvLSTMCell",
    "DepthDecoder",
    "DepthNet",
    "FirstLayer",
    "FlowNetS",
    "FlowNetSDecoder",
    "FlowNetSEncoder",
    "MemoryBuffer",
    "PairPoseNet",
    "RecurrentPoseNet",
    "ResNetEncoder",
    "SecondLayer",
    "SecondLayerInputs",
    "SecondLayerState",
    "WeightsError",
    "build_depth_net",
    "build_pose_net",
    "disp_to_depth",
    "load_flownet_weights",
    "load_flownets_weights",
    "load_torchvision_weights",
    "memory_readout",
]
