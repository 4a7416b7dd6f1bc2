"""latitude_export: the offline toolchain (synthetic city surveys, Mega-NeRF training, upstream
import, tile packing, regressor training and ONNX export). It imports ``latitude_edge``; the
onboard package never imports this one."""
