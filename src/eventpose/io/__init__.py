"""Reading and writing event data.

- :func:`read_sequence`: a folder or ``.zip`` in the Event Camera Dataset layout, a ROS 1
  ``.bag`` (:func:`read_bag`, :mod:`eventpose.io.rosbag`) or an HDF5 file
  (:mod:`eventpose.io.hdf5`), with a binary cache of their events (:mod:`eventpose.io.cache`);
- :func:`read_hdf5_events`, :func:`write_hdf5_events`: HDF5 event files (DSEC, Prophesee,
  column, (N, 4) and MVSEC layouts; written in DSEC's); :func:`convert`: any source into one
  (:func:`convert_to_hdf5`) or into the dataset's text layout (:func:`convert_to_text`);
- :func:`read_event_source`: any source, an events.txt too, its ground truth optional;
- :func:`read_events`, :func:`read_groundtruth`, :func:`read_calibration`: one file each;
- :func:`iter_events`: an events.txt (a file, a pipe, stdin) in validated chunks, as it arrives;
  :func:`iter_event_chunks`: any source in chunks, ``"-"`` for stdin;
- :func:`write_sequence`: the same layout, fast enough for a simulator's tens of millions of events;

Which reader a path goes to is :mod:`eventpose.io.sources`' choice; the rules every reader shares
(options, checks, the sensor-size rule, the sort by time) are :mod:`eventpose.io.columns`'. The
fast text parser lives in :mod:`eventpose.io.text`. Nothing here imports torch.
"""

from eventpose.io.columns import ReadOptions
from eventpose.io.ecd import read_calibration, read_groundtruth, write_sequence
from eventpose.io.hdf5 import read_hdf5_events, write_hdf5_events
from eventpose.io.rosbag import read_bag
from eventpose.io.sources import (
    Conversion,
    convert,
    convert_to_hdf5,
    convert_to_text,
    find_source,
    iter_event_chunks,
    iter_events,
    read_event_source,
    read_events,
    read_sequence,
    source_name,
)

__all__ = [
    "Conversion",
    "convert",
    "ReadOptions",
    "convert_to_hdf5",
    "convert_to_text",
    "find_source",
    "iter_event_chunks",
    "iter_events",
    "read_bag",
    "read_calibration",
    "read_event_source",
    "read_events",
    "read_groundtruth",
    "read_hdf5_events",
    "read_sequence",
    "source_name",
    "write_hdf5_events",
    "write_sequence",
]
