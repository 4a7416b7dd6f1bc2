"""Offline evaluation of the localiser: the paper's Tables I-IV on a map and a test flight.

- :mod:`.perturbation`: initial poses at an exact error from the truth (``perturb_pose``).
- :mod:`.plan`: the trials each table needs (``plan_trials``, ``TrialSpec``).
- :mod:`.runner`: runs them (``TrialRunner``) into :class:`~.records.TrialRecord` objects.
- :mod:`.images`: a dataset image undistorted, with its ideal camera (``undistort_image``; the bench uses it too).
- :mod:`.journal`: the resumable ``trials.jsonl`` log.
- :mod:`.tables`: the tables from the records (``compute_tables``).
- :mod:`.report` / :mod:`.figures`: ``eval.json``, ``eval.md`` and PNGs; :mod:`.paper`: the
  published numbers shown beside ours.

Poses are metric DRB c2w (3, 4); errors are metres (camera-centre distance) and degrees
(geodesic angle). The command is ``latitude-edge eval`` (:mod:`latitude_edge.commands.eval`).
"""
