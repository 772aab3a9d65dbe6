"""MCAP recordings of the daemon: writing (:mod:`.recorder`, a sink), the channel schemas and
Foxglove messages (:mod:`.schemas`, :mod:`.foxglove`), reading possibly unfinished files and
recovering them (:mod:`.reader`, :mod:`.recovery`), and replay (:mod:`.replay`).

Topics (all JSON, schema encoding ``jsonschema``; each schema stored once):

==========================  ============================  =====================================
topic                       schema                        content
==========================  ============================  =====================================
``/microrig/state``         ``microrig.CycleSnapshot``    ``CycleSnapshot.to_json_dict()``
``/microrig/event``         ``microrig.ModeEvent``        ``ModeEvent.to_json_dict()``
``/microrig/forces``        ``microrig.Forces``           u_a, u_r, u_s, u_d, u as x/y/z/norm
``/microrig/distance``      ``microrig.Distance``         closest distance, margin r, pairs
``/scene``                  ``foxglove.SceneUpdate``      the bodies' cylinders (3-D panel)
``/tf``                     ``foxglove.FrameTransform``   ``rig`` -> ``body/<name>``
``/log``                    ``foxglove.Log``              events and faults (Log panel)
``/camera/<name>/image``    ``foxglove.CompressedImage``  PNG or JPEG (:mod:`.images`), or
                            or ``foxglove.RawImage``      raw (:mod:`drivers.image_channel`)
==========================  ============================  =====================================

One time base: ``log_time`` = ``publish_time`` = the wall-clock time (ns) of the cycle (its
``wall_time_ns``), the event, or the frame's reception, never 0. The loop's monotonic ``t`` is in
the state message. Why JSON and not protobuf: zstd chunks shrink base64 image data back to
within a few % of its bytes, the images dominate the size, and JSON keeps the schemas ours and the
files readable without generated code.
"""
