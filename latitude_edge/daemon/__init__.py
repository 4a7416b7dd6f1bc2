"""The localisation daemon (``latitude-edge serve``).

- :mod:`.localiser`: the pipeline contract (:class:`~.localiser.Localiser`, ``Frame``,
  ``LocalisationResult``) and the watchdog / cancellation handle.
- :mod:`.frame_intake`, :mod:`.image_decode`: sample validation, decoding, undistortion.
- :mod:`.quality`, :mod:`.state`: the quality gate and ACQUIRING -> TRACKING -> LOST.
- :mod:`.autopilot_pose`: map-frame pose -> local NED / body FRD with covariance.
- :mod:`.eventlog`: rate-limited structured logging (text or JSON lines).
- :mod:`.factory`: building the configured localiser.
- :mod:`.service`: the serve loop.
"""
