"""Rerun recordings: the one module that calls the Rerun SDK (pinned to 0.41.x).

Writing: `Recorder` is a simulation observer (start/step/finish) with its own
recording stream (never the global one), sinking to a `.rrd` file, to a live
viewer over gRPC, or both. Reading: `read_frames` (the state at given times)
and `inspect_recording` (scene, duration, frame count, summary).

Entity layout (timelines `sim_time`, a duration in L/U0, and `event`, the
number of contact changes so far; every temporal row has both):

  /__properties/tfibre   recording property: layout format, fibre count, fibre
                         radius, sphere radius, column size, force scale
  /scene                 the resolved scene TOML (static text document)
  /summary               the run summary JSON (static text document, written at the end)
  /fibres                annotation context (static): class 0 static fibre,
                         1 in the sphere's cluster, 2 touching the sphere
  /fibres/static/<k>     fibres with index in [k CHUNK, (k+1) CHUNK) that are not in
                         the cluster (line strips with the fibre's radius, class 0,
                         `tfibre.Fibres:fibre_index`); a chunk is re-logged at a
                         frame only when one of its fibres moved or joined/left the cluster
                         (with hydrodynamics one slab of all fibres, in a monolayer slabs
                         of 96 fibres sorted by initial height: the indices say which)
  /fibres/moving         the sphere's cluster (the fibres that move; in a pinned
                         bed the touched ones), class 1 or 2, with fibre indices
  /sphere                sphere centre (a point with the sphere's radius)
  /sphere/path           the segment from the previous frame's centre to this one;
                         the default blueprint shows all segments up to the time cursor
  /column                the column's outline (static)
  /contacts              contact points (on body b, the fibre) of all active contacts
  /contacts/forces       normal force on the fibre (body b) at each contact point, an
                         arrow of length force * force_scale (1 / |W|: one sphere
                         weight draws 1 L)
                         With physics.friction > 0 (recording property friction = true):
                         /contacts points are coloured per contact, sliding red, sticking
                         blue (STICK_COLOUR, SLIDE_COLOUR), and
  /contacts/friction     the friction force on the fibre (body b) at each contact point,
                         arrows on the same scale as the normal forces
  /metrics/sphere_speed      |U| [U0]
  /metrics/running_cd        running drag coefficient: 1 / mean speed so far over the
                             measurement window (over the fall from the start until
                             the sphere is 0.5 L inside the window); its last value is
                             the summary's C_d
  /metrics/contacting_fibres fibres touching the sphere directly or through its cluster
  /metrics/events_per_time   contact changes per unit time since the previous frame
                             (at least half a frame interval back)
  /metrics/sphere_mode       monolayer only: the sphere's mode at the frame's step, from
                             the fibres touching it (0 free fall, 1 rolling, 2 blocked;
                             observables.sphere_modes)
  /plane/...                 monolayer only: a 2-D copy of /fibres, /sphere, /contacts and
                             /column at (x, column height - z), for the default layout's
                             face-on 2-D view (the reader uses the 3-D entities)

Frames are logged every `output.frame_interval` of sim time (at the first
step at or after each multiple, plus t = 0 and the end); static data once.
Frames are buffered and sent in columns (`send_columns`) every FLUSH_FRAMES
frames or FLUSH_SECONDS of wall time (LIVE_FLUSH_SECONDS when streaming). The default blueprint goes with the
data (at the end for a file, so the metric axes fit the data; at the start
for a live viewer). The Rerun calls run in a child process by default (see
`Recorder`), so recording costs the simulation little wall time.
"""


from .layout import (APPLICATION_ID, CHUNK, FORMAT, METRICS, PLANE_ONLY_METRICS, RecordingError,  # noqa: F401
                     _segments, default_blueprint, metric_ranges)
from .live import DEFAULT_LIVE_URL, check_live, live_url  # noqa: F401
from .reader import format_inspection, inspect_recording, read_frames  # noqa: F401
from .recorder import Recorder  # noqa: F401
