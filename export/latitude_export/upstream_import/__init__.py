"""Import of maps trained with the upstream Mega-NeRF / LATITUDE code (``docs/upstream.md`` §1, §2, §9).

Reading, one module per upstream file kind:

- :mod:`.archive`: what a ``.pt`` file is (TorchScript archive, torch.save pickle, neither),
  found from the zip entries and the pickle opcodes without unpickling anything;
- :mod:`.container`: the merged TorchScript container (``merge_submodules.py`` /
  ``convert_to_container.py``), read with ``torch.jit.load`` on CPU (forward is never called);
- :mod:`.checkpoints`: raw ``<iter>.pt`` training checkpoints (pickle: only with ``trust_pickle``);
- :mod:`.params`: ``params.pt`` (cluster parameters) and ``coordinates.pt``;
- :mod:`.config_files`: the training config (configargparse ``key: value`` or YAML),
  ``hparams.txt`` and ``image_indices.txt``, merged into :class:`.config_files.TrainingSettings`;
- :mod:`.architecture`: each cell's :class:`~latitude_edge.nerf.config.FieldConfig` from the
  tensor shapes, checked against the settings.

:mod:`.importer` puts them together into a :class:`~latitude_edge.maps.description.MapDescription`
and :class:`~latitude_edge.nerf.mega_nerf.MegaNeRF` and writes a tile pack. Problems the user
can fix raise :class:`.errors.UpstreamImportError`; doubtful but importable input warns with
:class:`.errors.UpstreamImportWarning`.
"""
