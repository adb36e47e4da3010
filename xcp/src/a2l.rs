//! The A2L (ASAM MCD-2 MC 1.7.1) generated from the description: the module, its memory
//! segments, one 1:1 conversion per unit, every measurement and characteristic, and the XCP
//! 1.1 IF_DATA (with the A2ML that defines it) of what [`crate::slave`] implements.

use crate::description::{Description, ScalarType, WritableWhile};
use crate::protocol::cmd;
use crate::slave::time_cycle;
use std::fmt::Write as _;

/// XCP protocol layer version in PROTOCOL_LAYER (1.1).
pub const XCP_PROTOCOL_VERSION: u16 = 0x0101;
/// XCP on CAN transport layer version in XCP_ON_CAN (1.1).
pub const XCP_ON_CAN_VERSION: u16 = 0x0101;

/// The optional commands the slave answers (OPTIONAL_CMD, the A2ML's names). CONNECT,
/// DISCONNECT, GET_STATUS and SYNCH are mandatory: the A2ML has no name for them.
pub const OPTIONAL_CMDS: [(&str, u8); 23] = [
    ("GET_COMM_MODE_INFO", cmd::GET_COMM_MODE_INFO),
    ("GET_ID", cmd::GET_ID),
    ("SET_MTA", cmd::SET_MTA),
    ("UPLOAD", cmd::UPLOAD),
    ("SHORT_UPLOAD", cmd::SHORT_UPLOAD),
    ("BUILD_CHECKSUM", cmd::BUILD_CHECKSUM),
    ("DOWNLOAD", cmd::DOWNLOAD),
    ("SET_CAL_PAGE", cmd::SET_CAL_PAGE),
    ("GET_CAL_PAGE", cmd::GET_CAL_PAGE),
    ("COPY_CAL_PAGE", cmd::COPY_CAL_PAGE),
    ("SET_DAQ_PTR", cmd::SET_DAQ_PTR),
    ("WRITE_DAQ", cmd::WRITE_DAQ),
    ("SET_DAQ_LIST_MODE", cmd::SET_DAQ_LIST_MODE),
    ("START_STOP_DAQ_LIST", cmd::START_STOP_DAQ_LIST),
    ("START_STOP_SYNCH", cmd::START_STOP_SYNCH),
    ("GET_DAQ_CLOCK", cmd::GET_DAQ_CLOCK),
    ("GET_DAQ_PROCESSOR_INFO", cmd::GET_DAQ_PROCESSOR_INFO),
    ("GET_DAQ_RESOLUTION_INFO", cmd::GET_DAQ_RESOLUTION_INFO),
    ("GET_DAQ_EVENT_INFO", cmd::GET_DAQ_EVENT_INFO),
    ("FREE_DAQ", cmd::FREE_DAQ),
    ("ALLOC_DAQ", cmd::ALLOC_DAQ),
    ("ALLOC_ODT", cmd::ALLOC_ODT),
    ("ALLOC_ODT_ENTRY", cmd::ALLOC_ODT_ENTRY),
];

/// Physical limits of an f32 measurement: finite, wider than any value the ECU produces.
pub const F32_LIMIT: f64 = 1e9;

/// The A2ML of the IF_DATA XCP this file uses: the XCP 1.1 common and CAN grammar (ASAM
/// MCD-1 XCP Part 2 and 3), limited to the blocks written here (no PGM, DAQ_EVENT, STIM-only
/// or other transport layers); each block it keeps is the standard's, field for field.
pub const XCP_A2ML: &str = r#"
    struct Protocol_Layer {
      uint;  /* XCP protocol layer version */
      uint;  /* T1 [ms] */
      uint;  /* T2 [ms] */
      uint;  /* T3 [ms] */
      uint;  /* T4 [ms] */
      uint;  /* T5 [ms] */
      uint;  /* T6 [ms] */
      uint;  /* T7 [ms] */
      uchar; /* MAX_CTO */
      uint;  /* MAX_DTO */
      enum {
        "BYTE_ORDER_MSB_LAST" = 0,
        "BYTE_ORDER_MSB_FIRST" = 1
      };
      enum {
        "ADDRESS_GRANULARITY_BYTE" = 1,
        "ADDRESS_GRANULARITY_WORD" = 2,
        "ADDRESS_GRANULARITY_DWORD" = 4
      };
      taggedstruct {
        ("OPTIONAL_CMD" enum {
          "GET_COMM_MODE_INFO" = 0xFB,
          "GET_ID" = 0xFA,
          "SET_REQUEST" = 0xF9,
          "GET_SEED" = 0xF8,
          "UNLOCK" = 0xF7,
          "SET_MTA" = 0xF6,
          "UPLOAD" = 0xF5,
          "SHORT_UPLOAD" = 0xF4,
          "BUILD_CHECKSUM" = 0xF3,
          "TRANSPORT_LAYER_CMD" = 0xF2,
          "USER_CMD" = 0xF1,
          "DOWNLOAD" = 0xF0,
          "DOWNLOAD_NEXT" = 0xEF,
          "DOWNLOAD_MAX" = 0xEE,
          "SHORT_DOWNLOAD" = 0xED,
          "MODIFY_BITS" = 0xEC,
          "SET_CAL_PAGE" = 0xEB,
          "GET_CAL_PAGE" = 0xEA,
          "GET_PAG_PROCESSOR_INFO" = 0xE9,
          "GET_SEGMENT_INFO" = 0xE8,
          "GET_PAGE_INFO" = 0xE7,
          "SET_SEGMENT_MODE" = 0xE6,
          "GET_SEGMENT_MODE" = 0xE5,
          "COPY_CAL_PAGE" = 0xE4,
          "CLEAR_DAQ_LIST" = 0xE3,
          "SET_DAQ_PTR" = 0xE2,
          "WRITE_DAQ" = 0xE1,
          "SET_DAQ_LIST_MODE" = 0xE0,
          "GET_DAQ_LIST_MODE" = 0xDF,
          "START_STOP_DAQ_LIST" = 0xDE,
          "START_STOP_SYNCH" = 0xDD,
          "GET_DAQ_CLOCK" = 0xDC,
          "READ_DAQ" = 0xDB,
          "GET_DAQ_PROCESSOR_INFO" = 0xDA,
          "GET_DAQ_RESOLUTION_INFO" = 0xD9,
          "GET_DAQ_LIST_INFO" = 0xD8,
          "GET_DAQ_EVENT_INFO" = 0xD7,
          "FREE_DAQ" = 0xD6,
          "ALLOC_DAQ" = 0xD5,
          "ALLOC_ODT" = 0xD4,
          "ALLOC_ODT_ENTRY" = 0xD3,
          "PROGRAM_START" = 0xD2,
          "PROGRAM_CLEAR" = 0xD1,
          "PROGRAM" = 0xD0,
          "PROGRAM_RESET" = 0xCF,
          "GET_PGM_PROCESSOR_INFO" = 0xCE,
          "GET_SECTOR_INFO" = 0xCD,
          "PROGRAM_PREPARE" = 0xCC,
          "PROGRAM_FORMAT" = 0xCB,
          "PROGRAM_NEXT" = 0xCA,
          "PROGRAM_MAX" = 0xC9,
          "PROGRAM_VERIFY" = 0xC8,
          "WRITE_DAQ_MULTIPLE" = 0xC7
        })*;
        "COMMUNICATION_MODE_SUPPORTED" taggedunion {
          "BLOCK" taggedstruct {
            "SLAVE";
            "MASTER" struct {
              uchar; /* MAX_BS */
              uchar; /* MIN_ST */
            };
          };
          "INTERLEAVED" uchar; /* QUEUE_SIZE */
        };
        "SEED_AND_KEY_EXTERNAL_FUNCTION" char[256];
        "MAX_DTO_STIM" uint;
      };
    };

    struct Daq {
      enum {
        "STATIC" = 0,
        "DYNAMIC" = 1
      };
      uint;  /* MAX_DAQ */
      uint;  /* MAX_EVENT_CHANNEL */
      uchar; /* MIN_DAQ */
      enum {
        "OPTIMISATION_TYPE_DEFAULT" = 0,
        "OPTIMISATION_TYPE_ODT_TYPE_16" = 1,
        "OPTIMISATION_TYPE_ODT_TYPE_32" = 2,
        "OPTIMISATION_TYPE_ODT_TYPE_64" = 3,
        "OPTIMISATION_TYPE_ODT_TYPE_ALIGNMENT" = 4,
        "OPTIMISATION_TYPE_MAX_ENTRY_SIZE" = 5
      };
      enum {
        "ADDRESS_EXTENSION_FREE" = 0,
        "ADDRESS_EXTENSION_ODT" = 1,
        "ADDRESS_EXTENSION_DAQ" = 3
      };
      enum {
        "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0,
        "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
        "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2,
        "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3
      };
      enum {
        "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1,
        "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
        "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4,
        "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8
      };
      uchar; /* MAX_ODT_ENTRY_SIZE_DAQ */
      enum {
        "NO_OVERLOAD_INDICATION" = 0,
        "OVERLOAD_INDICATION_PID" = 1,
        "OVERLOAD_INDICATION_EVENT" = 2
      };
      taggedstruct {
        "PRESCALER_SUPPORTED";
        "RESUME_SUPPORTED";
        "STORE_DAQ_SUPPORTED";
        block "STIM" struct {
          enum {
            "GRANULARITY_ODT_ENTRY_SIZE_STIM_BYTE" = 1,
            "GRANULARITY_ODT_ENTRY_SIZE_STIM_WORD" = 2,
            "GRANULARITY_ODT_ENTRY_SIZE_STIM_DWORD" = 4,
            "GRANULARITY_ODT_ENTRY_SIZE_STIM_DLONG" = 8
          };
          uchar; /* MAX_ODT_ENTRY_SIZE_STIM */
          taggedstruct {
            "BIT_STIM_SUPPORTED";
          };
        };
        block "TIMESTAMP_SUPPORTED" struct {
          uint; /* TIMESTAMP_TICKS */
          enum {
            "NO_TIME_STAMP" = 0,
            "SIZE_BYTE" = 1,
            "SIZE_WORD" = 2,
            "SIZE_DWORD" = 4
          };
          enum {
            "UNIT_1NS" = 0,
            "UNIT_10NS" = 1,
            "UNIT_100NS" = 2,
            "UNIT_1US" = 3,
            "UNIT_10US" = 4,
            "UNIT_100US" = 5,
            "UNIT_1MS" = 6,
            "UNIT_10MS" = 7,
            "UNIT_100MS" = 8,
            "UNIT_1S" = 9
          };
          taggedstruct {
            "TIMESTAMP_FIXED";
          };
        };
        "PID_OFF_SUPPORTED";
        (block "DAQ_LIST" struct {
          uint; /* DAQ_LIST_NUMBER */
          taggedstruct {
            "DAQ_LIST_TYPE" enum {
              "DAQ" = 1,
              "STIM" = 2,
              "DAQ_STIM" = 3
            };
            "MAX_ODT" uchar;
            "MAX_ODT_ENTRIES" uchar;
            "FIRST_PID" uchar;
            "EVENT_FIXED" uint;
            block "PREDEFINED" taggedstruct {
              (block "ODT" struct {
                uchar; /* ODT number */
                taggedstruct {
                  ("ODT_ENTRY" struct {
                    uchar; /* ODT_ENTRY number */
                    ulong; /* address */
                    uchar; /* address extension */
                    uchar; /* size */
                    uchar; /* BIT_OFFSET */
                  })*;
                };
              })*;
            };
          };
        })*;
        (block "EVENT" struct {
          char[101]; /* EVENT_CHANNEL_NAME */
          char[9];   /* EVENT_CHANNEL_SHORT_NAME */
          uint;      /* EVENT_CHANNEL_NUMBER */
          enum {
            "DAQ" = 1,
            "STIM" = 2,
            "DAQ_STIM" = 3
          };
          uchar; /* MAX_DAQ_LIST */
          uchar; /* TIME_CYCLE */
          uchar; /* TIME_UNIT */
          uchar; /* PRIORITY */
        })*;
      };
    };

    struct Pag {
      uchar; /* MAX_SEGMENTS */
      taggedstruct {
        "FREEZE_SUPPORTED";
      };
    };

    struct Segment {
      uchar; /* SEGMENT_NUMBER */
      uchar; /* number of pages */
      uchar; /* ADDRESS_EXTENSION */
      uchar; /* COMPRESSION_METHOD */
      uchar; /* ENCRYPTION_METHOD */
      taggedstruct {
        block "CHECKSUM" struct {
          enum {
            "XCP_ADD_11" = 1,
            "XCP_ADD_12" = 2,
            "XCP_ADD_14" = 3,
            "XCP_ADD_22" = 4,
            "XCP_ADD_24" = 5,
            "XCP_ADD_44" = 6,
            "XCP_CRC_16" = 7,
            "XCP_CRC_16_CITT" = 8,
            "XCP_CRC_32" = 9,
            "XCP_USER_DEFINED" = 255
          };
          taggedstruct {
            "MAX_BLOCK_SIZE" ulong;
            "EXTERNAL_FUNCTION" char[256];
          };
        };
        (block "PAGE" struct {
          uchar; /* PAGE_NUMBER */
          enum {
            "ECU_ACCESS_NOT_ALLOWED" = 0,
            "ECU_ACCESS_WITHOUT_XCP_ONLY" = 1,
            "ECU_ACCESS_WITH_XCP_ONLY" = 2,
            "ECU_ACCESS_DONT_CARE" = 3
          };
          enum {
            "XCP_READ_ACCESS_NOT_ALLOWED" = 0,
            "XCP_READ_ACCESS_WITHOUT_ECU_ONLY" = 1,
            "XCP_READ_ACCESS_WITH_ECU_ONLY" = 2,
            "XCP_READ_ACCESS_DONT_CARE" = 3
          };
          enum {
            "XCP_WRITE_ACCESS_NOT_ALLOWED" = 0,
            "XCP_WRITE_ACCESS_WITHOUT_ECU_ONLY" = 1,
            "XCP_WRITE_ACCESS_WITH_ECU_ONLY" = 2,
            "XCP_WRITE_ACCESS_DONT_CARE" = 3
          };
          taggedstruct {
            "INIT_SEGMENT" uchar;
          };
        })*;
        (block "ADDRESS_MAPPING" struct {
          ulong; /* source address */
          ulong; /* destination address */
          ulong; /* length */
        })*;
        "PGM_VERIFY" ulong;
      };
    };

    taggedstruct Common_Parameters {
      block "PROTOCOL_LAYER" struct Protocol_Layer;
      block "SEGMENT" struct Segment;
      block "DAQ" struct Daq;
      block "PAG" struct Pag;
    };

    struct CAN_Parameters {
      uint; /* XCP on CAN version */
      taggedstruct {
        "CAN_ID_BROADCAST" ulong;
        "CAN_ID_MASTER" ulong;
        "CAN_ID_SLAVE" ulong;
        "BAUDRATE" ulong;
        "SAMPLE_POINT" uchar;
        "SAMPLE_RATE" enum {
          "SINGLE" = 1,
          "TRIPLE" = 3
        };
        "BTL_CYCLES" uchar;
        "SJW" uchar;
        "SYNC_EDGE" enum {
          "SINGLE" = 1,
          "DUAL" = 2
        };
        "MAX_DLC_REQUIRED";
        (block "DAQ_LIST_CAN_ID" struct {
          uint; /* DAQ list number */
          taggedstruct {
            "VARIABLE";
            "FIXED" ulong;
          };
        })*;
      };
    };

    block "IF_DATA" taggedunion if_data {
      "XCP" struct {
        taggedstruct Common_Parameters;
        taggedstruct {
          block "XCP_ON_CAN" struct {
            struct CAN_Parameters;
            taggedstruct Common_Parameters;
          };
        };
      };
    };
"#;

/// `s` as an A2L string literal, quotes included (`"` and `\` escaped, control characters
/// as `\n`, `\r`, `\t` or a space).
pub fn quote(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if c.is_control() => out.push(' '),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A float as an A2L number that parses back to the same `f64`.
fn num(v: f64) -> String {
    if v == 0.0 || (1e-4..1e15).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// The physical range of a measurement of type `ty`.
pub fn type_limits(ty: ScalarType) -> (f64, f64) {
    match ty {
        ScalarType::F32 => (-F32_LIMIT, F32_LIMIT),
        ScalarType::U8 => (0.0, f64::from(u8::MAX)),
        ScalarType::U16 => (0.0, f64::from(u16::MAX)),
        ScalarType::U32 => (0.0, f64::from(u32::MAX)),
    }
}

/// The record layout of a scalar of type `ty`.
pub fn record_layout(ty: ScalarType) -> String {
    format!("RL_{}", ty.a2l())
}

/// The COMPU_METHOD names, one per distinct unit in order of first use (measurements, then
/// characteristics): `CM_` and the unit with other characters than letters and digits spelt
/// out or replaced by `_`; `CM_none` for no unit; a suffix where two would collide.
pub fn compu_methods(desc: &Description) -> Vec<(String, String)> {
    let units = desc
        .measurements
        .iter()
        .map(|m| &m.unit)
        .chain(desc.characteristics.iter().map(|c| &c.unit));
    let mut out: Vec<(String, String)> = Vec::new();
    for unit in units {
        if out.iter().any(|(u, _)| u == unit) {
            continue;
        }
        let mut base = String::from("CM_");
        for c in unit.chars() {
            match c {
                c if c.is_ascii_alphanumeric() => base.push(c),
                '/' => base.push_str("_per_"),
                '%' => base.push_str("pct"),
                _ => base.push('_'),
            }
        }
        if unit.is_empty() {
            base.push_str("none");
        }
        let mut name = base.clone();
        let mut n = 2;
        while out.iter().any(|(_, m)| *m == name) {
            name = format!("{base}_{n}");
            n += 1;
        }
        out.push((unit.clone(), name));
    }
    out
}

/// The event's XCP short name (at most 8 characters).
fn short_name(name: &str) -> &str {
    &name[..name.len().min(8)]
}

/// The A2L file of `desc`: module `desc.xcp.station`, byte order and alignment of the slave,
/// the calibration segment (two pages: 0 working, 1 reference) and the measurement area,
/// conversions, record layouts, measurements, characteristics and the XCP on CAN IF_DATA.
pub fn generate(desc: &Description) -> String {
    let x = &desc.xcp;
    let cms = compu_methods(desc);
    let cm = |unit: &str| {
        cms.iter()
            .find(|(u, _)| u == unit)
            .map(|(_, m)| m.as_str())
            .expect("every unit has a method")
    };
    let mut a = String::new();
    // writing to a String cannot fail
    macro_rules! w {
        ($($t:tt)*) => { writeln!(a, $($t)*).expect("write to String") };
    }
    w!(
        "/* {}.a2l: generated from dbc/calibration.toml by the xcp crate; do not edit. */",
        x.station
    );
    w!("ASAP2_VERSION 1 71");
    w!(
        "/begin PROJECT {} {}",
        x.station,
        quote("Active-suspension ECU")
    );
    w!(
        "  /begin HEADER {}",
        quote("XCP on CAN measurement and calibration of the suspension ECU")
    );
    w!("    VERSION {}", quote(env!("CARGO_PKG_VERSION")));
    w!("  /end HEADER");
    w!(
        "  /begin MODULE {} {}",
        x.station,
        quote("Suspension ECU, XCP slave")
    );
    w!("    /begin A2ML");
    a.push_str(XCP_A2ML);
    w!("    /end A2ML");

    w!(
        "    /begin MOD_COMMON {}",
        quote("Intel byte order, natural alignment")
    );
    w!("      DEPOSIT ABSOLUTE");
    w!("      BYTE_ORDER MSB_LAST");
    w!("      ALIGNMENT_BYTE 1");
    w!("      ALIGNMENT_WORD 2");
    w!("      ALIGNMENT_LONG 4");
    w!("      ALIGNMENT_INT64 8");
    w!("      ALIGNMENT_FLOAT32_IEEE 4");
    w!("      ALIGNMENT_FLOAT64_IEEE 8");
    w!("    /end MOD_COMMON");

    w!(
        "    /begin MOD_PAR {}",
        quote("Virtual address space, address extension 0")
    );
    w!(
        "      /begin MEMORY_SEGMENT calibration {}",
        quote("Characteristics: segment 0, page 0 working (RAM), page 1 reference (read-only)")
    );
    w!(
        "        DATA RAM INTERN {:#010X} {:#X} -1 -1 -1 -1 -1",
        desc.memory.calibration_base,
        desc.calibration_size
    );
    w!("        /begin IF_DATA XCP");
    w!("          /begin SEGMENT 0 2 0 0 0");
    w!("            /begin CHECKSUM XCP_CRC_32 MAX_BLOCK_SIZE 0x10000 /end CHECKSUM");
    w!("            /begin PAGE 0 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE XCP_WRITE_ACCESS_DONT_CARE INIT_SEGMENT 0 /end PAGE");
    w!("            /begin PAGE 1 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE XCP_WRITE_ACCESS_NOT_ALLOWED INIT_SEGMENT 0 /end PAGE");
    w!("          /end SEGMENT");
    w!("        /end IF_DATA");
    w!("      /end MEMORY_SEGMENT");
    w!(
        "      /begin MEMORY_SEGMENT measurement {}",
        quote("Measurements: sampled every control cycle (read-only)")
    );
    w!(
        "        VARIABLES RAM INTERN {:#010X} {:#X} -1 -1 -1 -1 -1",
        desc.memory.measurement_base,
        desc.measurement_size
    );
    w!("      /end MEMORY_SEGMENT");
    w!("    /end MOD_PAR");

    // T1 100 ms (the slave answers within a control cycle), T2 500 ms (BUILD_CHECKSUM), no
    // programming (T3..T5), no pre-action (T6, T7).
    w!("    /begin IF_DATA XCP");
    w!("      /begin PROTOCOL_LAYER");
    w!("        {XCP_PROTOCOL_VERSION:#06X} 100 500 0 0 0 0 0 8 8 BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE");
    w!("        /* mandatory: CONNECT DISCONNECT GET_STATUS SYNCH */");
    for (name, _) in OPTIONAL_CMDS {
        w!("        OPTIONAL_CMD {name}");
    }
    w!("      /end PROTOCOL_LAYER");
    // dynamic DAQ: up to max_odt ODTs in all and max_odt_entries per ODT (refused beyond
    // with ERR_MEMORY_OVERFLOW; the A2L has no field for these with dynamic lists)
    w!("      /begin DAQ");
    w!(
        "        /* at most {} ODTs in all, {} entries per ODT */",
        x.max_odt,
        x.max_odt_entries
    );
    w!(
        "        DYNAMIC {} {} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {} NO_OVERLOAD_INDICATION",
        x.max_daq,
        desc.events.len(),
        crate::slave::MAX_ODT_ENTRY_SIZE
    );
    w!("        PRESCALER_SUPPORTED");
    w!(
        "        /begin TIMESTAMP_SUPPORTED {} SIZE_DWORD UNIT_1US /end TIMESTAMP_SUPPORTED",
        x.timestamp_ticks_us
    );
    for e in &desc.events {
        let (cycle, unit) = time_cycle(e.period_us);
        w!(
            "        /begin EVENT {} {} {} DAQ 0xFF {cycle} {unit} 0 /end EVENT /* on each {} */",
            quote(&e.name),
            quote(short_name(&e.name)),
            e.channel,
            e.message.name
        );
    }
    w!("      /end DAQ");
    w!("      /begin PAG 1 /end PAG");
    w!("      /begin XCP_ON_CAN {XCP_ON_CAN_VERSION:#06X}");
    w!("        CAN_ID_MASTER {:#X}", x.master_id);
    w!("        CAN_ID_SLAVE {:#X}", x.slave_id);
    w!("        BAUDRATE {}", x.bitrate);
    w!("      /end XCP_ON_CAN");
    w!("    /end IF_DATA");

    for (unit, name) in &cms {
        w!(
            "    /begin COMPU_METHOD {name} {} IDENTICAL \"%12.6\" {} /end COMPU_METHOD",
            quote(&format!("1:1 [{unit}]")),
            quote(unit)
        );
    }
    for ty in [
        ScalarType::F32,
        ScalarType::U8,
        ScalarType::U16,
        ScalarType::U32,
    ] {
        w!(
            "    /begin RECORD_LAYOUT {} FNC_VALUES 1 {} COLUMN_DIR DIRECT /end RECORD_LAYOUT",
            record_layout(ty),
            ty.a2l()
        );
    }

    for m in &desc.measurements {
        let (lo, hi) = type_limits(m.ty);
        w!(
            "    /begin MEASUREMENT {} {}",
            m.name,
            quote(&m.description)
        );
        w!(
            "      {} {} 0 0 {} {}",
            m.ty.a2l(),
            cm(&m.unit),
            num(lo),
            num(hi)
        );
        w!("      ECU_ADDRESS {:#010X}", m.address);
        if m.ty != ScalarType::F32 {
            w!("      FORMAT \"%10.0\"");
        }
        w!("    /end MEASUREMENT");
    }

    for c in &desc.characteristics {
        let (while_, text) = match c.writable {
            WritableWhile::Active => (
                "may change while ACTIVE",
                "ACTIVE: may change in any supervisor state",
            ),
            WritableWhile::Safe => (
                "may change only in SAFE",
                "SAFE: may change only while the supervisor is SAFE (else ERR_WRITE_PROTECTED)",
            ),
        };
        w!(
            "    /begin CHARACTERISTIC {} {}",
            c.name,
            quote(&format!("{} ({while_})", c.description))
        );
        w!(
            "      VALUE {:#010X} {} {} {} {} {}",
            c.address,
            record_layout(ScalarType::F32),
            num(c.max - c.min),
            cm(&c.unit),
            num(c.min),
            num(c.max)
        );
        // the description has no wider range: the configuration validator decides
        w!("      EXTENDED_LIMITS {} {}", num(c.min), num(c.max));
        w!("      /begin ANNOTATION");
        w!("        ANNOTATION_LABEL \"writable\"");
        w!("        ANNOTATION_ORIGIN \"dbc/calibration.toml\"");
        w!(
            "        /begin ANNOTATION_TEXT {} {} /end ANNOTATION_TEXT",
            quote(text),
            quote(&format!("configuration key {}", c.key))
        );
        w!("      /end ANNOTATION");
        w!("    /end CHARACTERISTIC");
    }

    w!("  /end MODULE");
    w!("/end PROJECT");
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quote_escapes_quotes_backslashes_and_newlines() {
        assert_eq!(quote(r#"a "b" \c"#), r#""a \"b\" \\c""#);
        assert_eq!(quote("x\ny\u{7}"), r#""x\ny ""#);
    }

    #[test]
    fn every_optional_command_has_the_a2ml_code_of_its_name() {
        for (name, code) in OPTIONAL_CMDS {
            let entry = format!("\"{name}\" = {code:#04X}");
            assert!(XCP_A2ML.contains(&entry), "{entry} in the A2ML");
        }
    }

    #[test]
    fn colliding_unit_names_get_distinct_methods() {
        let t = crate::description::SHIPPED
            .replace("unit = \"N/s\"", "unit = \"N_per_s\"")
            .replace("unit = \"1/s\"", "unit = \"N/s\"");
        let d = Description::parse(&t, "t.toml").unwrap();
        let cms = compu_methods(&d);
        let names: std::collections::BTreeSet<_> = cms.iter().map(|(_, m)| m).collect();
        assert_eq!(names.len(), cms.len(), "{cms:?}");
        assert!(
            cms.iter()
                .any(|(u, m)| u == "N_per_s" && m == "CM_N_per_s_2"),
            "{cms:?}"
        );
    }
}
