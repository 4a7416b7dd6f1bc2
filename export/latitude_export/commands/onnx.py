"""``latitude-export onnx``: export a regressor (ours or an upstream DFNet) to the prior contract."""

from __future__ import annotations

import argparse
from pathlib import Path

from latitude_edge.cli_common import UserError, size_argument
from latitude_edge.prior import PriorContract

from ..regressor.checkpoint import load_checkpoint
from ..regressor.dfnet import dfnet_prior
from ..regressor.network import IMAGENET_MEAN, IMAGENET_STD
from ..regressor.onnx_export import ParityError, check_parity, export_prior

HELP = "Export the pose regressor (or an upstream DFNet checkpoint) to ONNX for the onboard prior."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options: one source (--checkpoint or --upstream-dfnet + --coordinates), --out, --opset."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="regressor checkpoint (.safetensors or .json of train-regressor)")
    src.add_argument("--upstream-dfnet", type=Path, metavar="PT", help="LATITUDE/DFNet state dict (checkpoint-*.pt)")
    parser.add_argument("--coordinates", type=Path, metavar="PT", help="the dataset's coordinates.pt (with --upstream-dfnet)")
    parser.add_argument("--input-size", type=size_argument, metavar="WxH",
                        help="DFNet input size: the training images downscaled by upstream df (2); required with --upstream-dfnet")
    parser.add_argument("--out", required=True, type=Path, help="ONNX file to write")
    parser.add_argument("--opset", type=int, default=17)


def run(args: argparse.Namespace) -> int:
    """Export, then print the torch/onnxruntime parity (fails above 1e-4)."""
    try:
        if args.checkpoint is not None:
            if args.coordinates is not None or args.input_size is not None:
                raise UserError("--coordinates and --input-size go with --upstream-dfnet (a checkpoint records its own)")
            model, _ = load_checkpoint(args.checkpoint)
            c = model.config
            contract = PriorContract(c.input_height, c.input_width, c.mean, c.std, f"latitude regressor ({c.backbone}) {args.checkpoint.name}")
        else:
            if args.coordinates is None or args.input_size is None:
                raise UserError("--upstream-dfnet needs --coordinates coordinates.pt and --input-size WxH")
            model = dfnet_prior(args.upstream_dfnet, args.coordinates)
            width, height = args.input_size
            contract = PriorContract(height, width, IMAGENET_MEAN, IMAGENET_STD, f"upstream DFNet {args.upstream_dfnet.name}")
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None
    export_prior(model, args.out, contract, args.opset)
    try:
        parity = check_parity(model, args.out)
    except ParityError as e:
        args.out.unlink()
        raise UserError(f"{e}; the file was removed") from None
    print(parity.describe())
    print(f"wrote {args.out} ({contract.input_width}x{contract.input_height} input, {args.out.stat().st_size / 1e6:.1f} MB)")
    return 0
