"""XCP on CAN through the CAN bridge's python-can bus (``--xcp can`` with ``--can``).

The identifiers are the DBC's messages ``XCP_Master`` (commands, master -> slave) and
``XCP_Slave`` (responses, events and DAQ packets, slave -> master); one XCP packet per frame,
MAX_CTO = MAX_DTO = 8, frames padded to 8 bytes (the DBC's length).
"""

from __future__ import annotations

from functools import lru_cache

MASTER_MESSAGE = "XCP_Master"
SLAVE_MESSAGE = "XCP_Slave"


@lru_cache(maxsize=1)
def xcp_ids() -> tuple[int, int] | None:
    """(master -> slave, slave -> master) frame ids from the shipped DBC; None when it has none."""
    from bench.can.dbc import load_dbc

    db = load_dbc()
    try:
        return db.get_message_by_name(MASTER_MESSAGE).frame_id, db.get_message_by_name(SLAVE_MESSAGE).frame_id
    except KeyError:
        return None
