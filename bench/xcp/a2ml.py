"""The A2ML block of the bench's A2L: the declaration of its ``IF_DATA XCP``.

A tool (CANape, INCA, pya2ldb, a2ltool) reads an IF_DATA block through the A2ML the A2L carries;
without one it cannot interpret the XCP transport and DAQ parameters. This is the part of the ASAM
MCD-1 XCP 1.4 A2ML (the standard's ``XCP_vX_Y_common.aml``, ``XCP_vX_Y_on_UDP_IP.aml``,
``..._on_TCP_IP.aml``, ``..._on_CAN.aml``) that the bench's A2L uses, with the standard's keywords,
order, types and enumeration values, so IF_DATA written against the full published A2ML reads the
same here: ``Common_Parameters`` (PROTOCOL_LAYER, SEGMENT with CHECKSUM and PAGE, DAQ with EVENT
and TIMESTAMP_SUPPORTED, PAG, DAQ_EVENT), ``XCP_ON_TCP_IP``, ``XCP_ON_UDP_IP`` and
``XCP_ON_CAN``. What the bench never writes (STIM, predefined DAQ lists, time correlation, CAN FD,
ECU states, programming) is left out; a tool meets none of it in the file.
"""

from __future__ import annotations

from bench.xcp.protocol import Cmd

CHECKSUM_TYPES = {"XCP_ADD_11": 0x01, "XCP_ADD_12": 0x02, "XCP_ADD_14": 0x03, "XCP_ADD_22": 0x04,
                  "XCP_ADD_24": 0x05, "XCP_ADD_44": 0x06, "XCP_CRC_16": 0x07, "XCP_CRC_16_CITT": 0x08,
                  "XCP_CRC_32": 0x09, "XCP_USER_DEFINED": 0xFF}  # BUILD_CHECKSUM's types (XCP 1.x)
TIME_UNITS = ("UNIT_1NS", "UNIT_10NS", "UNIT_100NS", "UNIT_1US", "UNIT_10US", "UNIT_100US", "UNIT_1MS",
              "UNIT_10MS", "UNIT_100MS", "UNIT_1S", "UNIT_1PS", "UNIT_10PS", "UNIT_100PS")


def _enum(values: dict[str, int], indent: str) -> str:
    body = ",\n".join(f'{indent}  "{k}" = {v}' for k, v in values.items())
    return f"enum {{\n{body}\n{indent}}}"


def _ip_parameters(name: str) -> str:
    return f"""  struct {name} {{
    uint;  /* XCP on Ethernet version */
    uint;  /* port */
    taggedunion {{ "HOST_NAME" char[256]; "ADDRESS" char[15]; "IPV6" char[39]; }};
    taggedstruct {{ "MAX_BUS_LOAD" ulong; "MAX_BIT_RATE" ulong; }};
    taggedstruct {{ "PACKET_ALIGNMENT" enum {{ "PACKET_ALIGNMENT_8" = 0, "PACKET_ALIGNMENT_16" = 1,
                                              "PACKET_ALIGNMENT_32" = 2 }}; }};
    taggedstruct {{ ("OPTIONAL_TL_SUBCMD" enum {{ "GET_SLAVE_ID" = 0xFF, "GET_SLAVE_ID_EXTENDED" = 0xFD,
                                                 "SET_SLAVE_IP_ADDRESS" = 0xFC,
                                                 "GET_DAQ_CLOCK_MULTICAST" = 0xFA }})*; }};
  }};
"""


def a2ml() -> str:
    """The ``/begin A2ML ... /end A2ML`` block (indented for a MODULE)."""
    cmds = {c.name: int(c) for c in Cmd if c not in (Cmd.CONNECT, Cmd.DISCONNECT, Cmd.GET_STATUS, Cmd.SYNCH)}
    units = {u: i for i, u in enumerate(TIME_UNITS)}
    return f"""    /begin A2ML
  struct Protocol_Layer {{
    uint; uint; uint; uint; uint; uint; uint; uint;  /* version, T1..T7 [ms] */
    uchar;  /* MAX_CTO */
    uint;  /* MAX_DTO */
    enum {{ "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 }};
    enum {{ "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2, "ADDRESS_GRANULARITY_DWORD" = 4 }};
    taggedstruct {{
      ("OPTIONAL_CMD" {_enum(cmds, "      ")})*;
      "COMMUNICATION_MODE_SUPPORTED" taggedunion {{
        "BLOCK" taggedstruct {{ "SLAVE"; "MASTER" struct {{ uchar; uchar; }}; }};
        "INTERLEAVED" uchar;
      }};
      "SEED_AND_KEY_EXTERNAL_FUNCTION" char[256];
      "MAX_DTO_STIM" uint;
    }};
  }};
  struct Daq {{
    enum {{ "STATIC" = 0, "DYNAMIC" = 1 }};
    uint;  /* MAX_DAQ */
    uint;  /* MAX_EVENT_CHANNEL */
    uchar;  /* MIN_DAQ */
    enum {{ "OPTIMISATION_TYPE_DEFAULT" = 0, "OPTIMISATION_TYPE_ODT_TYPE_16" = 1, "OPTIMISATION_TYPE_ODT_TYPE_32" = 2,
           "OPTIMISATION_TYPE_ODT_TYPE_64" = 3, "OPTIMISATION_TYPE_ODT_TYPE_ALIGNMENT" = 4,
           "OPTIMISATION_TYPE_MAX_ENTRY_SIZE" = 5 }};
    enum {{ "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3 }};
    enum {{ "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0, "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
           "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2, "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3 }};
    enum {{ "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
           "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8 }};
    uchar;  /* MAX_ODT_ENTRY_SIZE_DAQ */
    enum {{ "NO_OVERLOAD_INDICATION" = 0, "OVERLOAD_INDICATION_PID" = 1, "OVERLOAD_INDICATION_EVENT" = 2 }};
    taggedstruct {{
      "PRESCALER_SUPPORTED";
      "RESUME_SUPPORTED";
      block "TIMESTAMP_SUPPORTED" struct {{
        uint;  /* ticks per unit */
        enum {{ "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 }};
        {_enum(units, "        ")};
        taggedstruct {{ "TIMESTAMP_FIXED"; }};
      }};
      (block "EVENT" struct {{
        char[101];  /* name */
        char[9];  /* short name */
        uint;  /* channel number */
        enum {{ "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 }};
        uchar;  /* MAX_DAQ_LIST */
        uchar;  /* TIME_CYCLE */
        uchar;  /* TIME_UNIT */
        uchar;  /* PRIORITY */
      }})*;
    }};
  }};
  taggedunion Daq_Event {{
    "FIXED_EVENT_LIST" taggedstruct {{ ("EVENT" uint)*; }};
    "VARIABLE" taggedstruct {{
      block "AVAILABLE_EVENT_LIST" taggedstruct {{ ("EVENT" uint)*; }};
      block "DEFAULT_EVENT_LIST" taggedstruct {{ ("EVENT" uint)*; }};
    }};
  }};
  struct Pag {{
    uchar;  /* MAX_SEGMENTS */
    taggedstruct {{ "FREEZE_SUPPORTED"; }};
  }};
  struct Segment {{
    uchar;  /* SEGMENT_NUMBER */
    uchar;  /* number of pages */
    uchar;  /* ADDRESS_EXTENSION */
    uchar;  /* COMPRESSION_METHOD */
    uchar;  /* ENCRYPTION_METHOD */
    taggedstruct {{
      block "CHECKSUM" struct {{
        {_enum(CHECKSUM_TYPES, "        ")};
        taggedstruct {{ "MAX_BLOCK_SIZE" ulong; "EXTERNAL_FUNCTION" char[256]; "MTA_BLOCK_SIZE_ALIGN" uint; }};
      }};
      (block "PAGE" struct {{
        uchar;  /* PAGE_NUMBER */
        enum {{ "ECU_ACCESS_NOT_ALLOWED" = 0, "ECU_ACCESS_WITHOUT_XCP_ONLY" = 1, "ECU_ACCESS_WITH_XCP_ONLY" = 2,
               "ECU_ACCESS_DONT_CARE" = 3 }};
        enum {{ "XCP_READ_ACCESS_NOT_ALLOWED" = 0, "XCP_READ_ACCESS_WITHOUT_ECU_ONLY" = 1,
               "XCP_READ_ACCESS_WITH_ECU_ONLY" = 2, "XCP_READ_ACCESS_DONT_CARE" = 3 }};
        enum {{ "XCP_WRITE_ACCESS_NOT_ALLOWED" = 0, "XCP_WRITE_ACCESS_WITHOUT_ECU_ONLY" = 1,
               "XCP_WRITE_ACCESS_WITH_ECU_ONLY" = 2, "XCP_WRITE_ACCESS_DONT_CARE" = 3 }};
        taggedstruct {{ "INIT_SEGMENT" uchar; }};
      }})*;
    }};
  }};
  taggedstruct Common_Parameters {{
    block "PROTOCOL_LAYER" struct Protocol_Layer;
    block "SEGMENT" struct Segment;
    block "DAQ" struct Daq;
    block "PAG" struct Pag;
    block "DAQ_EVENT" taggedunion Daq_Event;
  }};
{_ip_parameters("TCP_IP_Parameters")}{_ip_parameters("UDP_IP_Parameters")}  struct CAN_Parameters {{
    uint;  /* XCP on CAN version */
    taggedstruct {{
      "CAN_ID_BROADCAST" ulong;
      "CAN_ID_MASTER" ulong;
      "CAN_ID_MASTER_INCREMENTAL";
      "CAN_ID_SLAVE" ulong;
      "CAN_ID_GET_DAQ_CLOCK_MULTICAST" ulong;
      "BAUDRATE" ulong;
      "SAMPLE_POINT" uchar;
      "SAMPLE_RATE" enum {{ "SINGLE" = 1, "TRIPLE" = 3 }};
      "BTL_CYCLES" uchar;
      "SJW" uchar;
      "SYNC_EDGE" enum {{ "SINGLE" = 1, "DUAL" = 2 }};
      "MAX_DLC_REQUIRED";
      "MAX_BUS_LOAD" ulong;
    }};
  }};
  block "IF_DATA" taggedunion if_data {{
    "XCP" struct {{
      taggedstruct Common_Parameters;
      taggedstruct {{
        block "XCP_ON_TCP_IP" struct {{ struct TCP_IP_Parameters; taggedstruct Common_Parameters; }};
        block "XCP_ON_UDP_IP" struct {{ struct UDP_IP_Parameters; taggedstruct Common_Parameters; }};
        block "XCP_ON_CAN" struct {{ struct CAN_Parameters; taggedstruct Common_Parameters; }};
      }};
    }};
  }};
    /end A2ML"""


__all__ = ["CHECKSUM_TYPES", "a2ml"]
