#!/usr/bin/env python3
"""Write an AEDAT 4 file with iniVation's own writer (dv-processing, PyPI), for hmdkit's decoder
test. Usage: aedat4_write.py OUT.aedat4 COMPRESSION(NONE|LZ4|LZ4_HIGH|ZSTD|ZSTD_HIGH) EVENTS.json

EVENTS.json: [[t_us, x, y, on], ...] (time-ordered), written in packets of 1000 events.
"""
import json
import sys

import dv_processing as dv


def main():
    out, comp, events = sys.argv[1:4]
    ev = json.load(open(events))
    cfg = dv.io.MonoCameraWriter.EventOnlyConfig("DVXplorer_test", (640, 480))
    cfg.compression = getattr(dv.CompressionType, comp)
    w = dv.io.MonoCameraWriter(out, cfg)
    for i in range(0, len(ev), 1000):
        store = dv.EventStore()
        for t, x, y, on in ev[i:i + 1000]:
            store.push_back(int(t), int(x), int(y), bool(on))
        w.writeEvents(store)
    del w


if __name__ == "__main__":
    main()
