#!/usr/bin/env python3
"""Summarise a recorded bag with rosbags: messages per topic, terrain segments
crossed, policy selections, distance travelled (custom messages are decoded from
the bag's own embedded schemas)."""
import json
import sys
from collections import Counter
from pathlib import Path

from rosbags.highlevel import AnyReader


def main(path):
    counts = Counter()
    terrains, selections = [], []
    first = last = None
    with AnyReader([Path(path)]) as r:
        for con, _, raw in r.messages():
            counts[con.topic] += 1
            if con.topic == "/terrain/estimate":
                m = r.deserialize(raw, con.msgtype)
                if not terrains or terrains[-1] != m.terrain:
                    terrains.append(m.terrain)
            elif con.topic == "/selector/active_policy":
                m = r.deserialize(raw, con.msgtype)
                sel = f"{m.terrain}->{m.policy_name}{' (fallback)' if m.fallback else ''}"
                if not selections or selections[-1] != sel:
                    selections.append(sel)
            elif con.topic == "/odom":
                m = r.deserialize(raw, con.msgtype)
                p = m.pose.pose.position
                first = first or (p.x, p.y)
                last = (p.x, p.y)
    print(json.dumps({
        "bag": str(path),
        "messages": dict(counts),
        "terrain_sequence": terrains,
        "selections": selections,
        "distance_x_m": round(last[0] - first[0], 2) if first else 0.0,
    }, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
