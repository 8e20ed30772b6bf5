"""msbs_bag: rosbag2 bags for the MSBS graph, on the `rosbags` library (no rclpy).

One module per role; the names below are the package's public ones, so callers write
`import msbs_bag as bag` and `bag.BagWriter`, `bag.read_series`, ...:

- `errors`: BagError and its kinds (path, exists, disk full, write, read);
- `msgtypes`: the typestore (Jazzy's plus msbs_interfaces), which types lead with a time
  stamp, and that stamp read from the CDR bytes;
- `writer`: `BagWriter` (flushes every `flush_period`, so a killed writer leaves what it
  flushed readable), `check_output_path`, `write_messages`;
- `topics`: which of the graph's topics a recorder records (`recordable_topics`);
- `scan`: recovery reading of a bag without metadata.yaml (MCAP chunks in file order up
  to the first torn record; a sqlite3 journal rolled back);
- `reader`: `bag_info`, `read_messages` (complete bags through rosbags' reader, the
  others through `scan`);
- `series`: `read_series`, a bag as numpy columns per topic;
- `meta`: what produced a bag (every node's parameters, the command, the msbs version) in
  the bag's rosbag2 custom_data (imported by name: `from msbs_bag import meta`).

Layer (docs/architecture.md): the standard library, numpy, yaml, rosbags and
ament_index_python (to find the msbs_interfaces .msg files) only; imported by
msbs_report and msbs_bringup, never by a lower layer.
"""

from msbs_bag.errors import (
    BagDiskFullError,
    BagError,
    BagExistsError,
    BagPathError,
    BagReadError,
    BagWriteError,
)
from msbs_bag.msgtypes import (
    INTERFACES_PACKAGE,
    cdr_stamp_ns,
    interfaces_msg_dir,
    stamped_types,
    typestore,
)
from msbs_bag.reader import BagInfo, TopicInfo, bag_info, read_messages
from msbs_bag.series import read_series
from msbs_bag.topics import recordable_topics
from msbs_bag.writer import (
    BAG_VERSION,
    DEFAULT_FLUSH_PERIOD_S,
    DEFAULT_STORAGE,
    STORAGES,
    BagWriter,
    check_output_path,
    write_messages,
)

__all__ = [
    "BAG_VERSION",
    "DEFAULT_FLUSH_PERIOD_S",
    "DEFAULT_STORAGE",
    "INTERFACES_PACKAGE",
    "STORAGES",
    "BagDiskFullError",
    "BagError",
    "BagExistsError",
    "BagInfo",
    "BagPathError",
    "BagReadError",
    "BagWriteError",
    "BagWriter",
    "TopicInfo",
    "bag_info",
    "cdr_stamp_ns",
    "check_output_path",
    "interfaces_msg_dir",
    "read_messages",
    "read_series",
    "recordable_topics",
    "stamped_types",
    "typestore",
    "write_messages",
]
