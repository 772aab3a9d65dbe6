"""MCAP recordings of the daemon: writing (:mod:`.recorder`, a sink), the channel schemas and
Foxglove messages (:mod:`.schemas`, :mod:`.foxglove`), reading possibly unfinished files and
recovering them (:mod:`.reader`, :mod:`.recovery`), and replay (:mod:`.replay`).

Topics (all JSON, schema encoding ``jsonschema``):

==========================  ==========================  =======================================
topic                       schema                      content
==========================  ==========================  =======================================
``/microrig/state``         ``microrig.CycleSnapshot``  ``CycleSnapshot.to_json_dict()``
``/microrig/event``         ``microrig.ModeEvent``      ``ModeEvent.to_json_dict()``
``/scene``                  ``foxglove.SceneUpdate``    the bodies' cylinders (3-D panel)
``/tf``                     ``foxglove.FrameTransform`` ``rig`` -> ``body/<name>``
``/log``                    ``foxglove.Log``            events and faults (Log panel)
``/camera/<name>/image``    ``foxglove.RawImage``       :mod:`drivers.image_channel`
==========================  ==========================  =======================================

``log_time`` is ``wall_time_ns`` of the snapshot (or of the event / frame reception), so
Foxglove's timeline is wall-clock; ``publish_time`` is the loop's monotonic ``t`` in ns.
"""
