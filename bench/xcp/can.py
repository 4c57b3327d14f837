"""XCP on CAN through the CAN bridge's python-can bus (``--xcp can`` with ``--can``).

The identifiers are the DBC's messages ``XCP_Master`` (commands, master -> slave) and
``XCP_Slave`` (responses, events and DAQ packets, slave -> master); one XCP packet per frame,
MAX_CTO = MAX_DTO = 8, frames padded to 8 bytes (the DBC's length).
"""

from __future__ import annotations

from functools import lru_cache

CAN_MAX_DLC = 8
MASTER_MESSAGE = "XCP_Master"
SLAVE_MESSAGE = "XCP_Slave"


@lru_cache(maxsize=1)
def xcp_ids() -> tuple[int, int] | None:
    """(master -> slave, slave -> master) frame ids from the shipped DBC; None when it has none."""
    from bench.can.dbc import load_dbc  # (cantools: only XCP on CAN reads the DBC, not bench.xcp.a2l's import)

    db = load_dbc()
    try:
        return db.get_message_by_name(MASTER_MESSAGE).frame_id, db.get_message_by_name(SLAVE_MESSAGE).frame_id
    except KeyError:
        return None


class CanXcp:
    """The slave's CAN transport: command frames routed from the bridge's RX thread, responses and
    DAQ packets sent through the bridge (logged in its BLF)."""

    def __init__(self, slave, bridge) -> None:
        ids = xcp_ids()
        if ids is None:  # pragma: no cover - the shipped DBC has them
            raise RuntimeError("the DBC has no XCP_Master/XCP_Slave frames")
        self.master_id, self.slave_id = ids
        self.slave, self.bridge = slave, bridge
        self.frames_in = 0
        self.bad_frames = 0
        self.frames_out = 0
        slave.send_dto = self.send_packets
        import threading

        self._lock = threading.Lock()

    def start(self) -> None:
        self.bridge.route(self.master_id, self.on_frame)

    def on_frame(self, msg) -> None:
        self.frames_in += 1
        if msg.is_remote_frame or msg.is_error_frame or not msg.data:
            self.bad_frames += 1
            return
        if not self.slave.take_budget():
            return
        out = self.slave.handle(bytes(msg.data))
        if out:
            self.send_packets(out)

    def send_packets(self, packets: list[bytes]) -> int:
        import can

        lost = 0
        with self._lock:
            for p in packets:
                msg = can.Message(arbitration_id=self.slave_id, is_extended_id=False,
                                  data=p + bytes(CAN_MAX_DLC - len(p)) if len(p) < CAN_MAX_DLC else p)
                if self.bridge.send_frame(msg, self.slave.t_s):
                    self.frames_out += 1
                else:
                    lost += 1
        return lost

    def close(self) -> None:
        self.bridge.route(self.master_id, None)
        self.slave.close_sessions()

    def stats(self) -> dict:
        return {"transport": "can", "master_id": f"0x{self.master_id:X}", "slave_id": f"0x{self.slave_id:X}",
                "frames_in": self.frames_in, "frames_out": self.frames_out, "bad_frames": self.bad_frames}
