"""The daemon's links to the outside: Zenoh (frames in, pose and status out) and MAVLink.

- :mod:`.frame_codec`: our versioned camera-frame payload.
- :mod:`.ros_cdr`: sensor_msgs/Image and CompressedImage in CDR (zenoh-bridge-ros2dds, rmw_zenoh).
- :mod:`.zenoh_io`: session, latest-frame-wins subscriber, pose publisher, status, liveliness.
- :mod:`.mavlink_transport`: udpout / udpin / tcp / serial byte transports.
- :mod:`.mavlink_out`: the MAVLink 2 link to the autopilot (pose, heartbeat, origin, TIMESYNC).
- :mod:`.clock`: the one clock behind capture stamps, ``usec`` and TIMESYNC.
"""
