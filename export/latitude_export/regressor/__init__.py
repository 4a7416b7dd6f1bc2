"""The pose regressor (place-recognition stage of LATITUDE, paper section IV-B).

- :mod:`.backbones`: VGG16 features (torchvision layer indices, so DFNet ``encoder.*`` keys
  load) and a light MobileNet-like backbone trained from scratch.
- :mod:`.network`: :class:`~.network.PoseRegressor` (backbone -> global average pool -> 4 FC
  layers -> metric DRB position + unit quaternion) and its JSON config.
- :mod:`.loss`: the paper's ``L_real + beta * L_syn`` loss.
- :mod:`.augmentation`: NeRF-rendered view synthesis (pose sampling, appearance mixing, refresh).
- :mod:`.checkpoint`, :mod:`.train`, :mod:`.report`: training and its outputs.
- :mod:`.onnx_export`, :mod:`.dfnet`: the ONNX prior contract writer and the DFNet importer.
"""
