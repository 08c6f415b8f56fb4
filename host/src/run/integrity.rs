//! Files that say when they are damaged: a format tag and a CRC-32C over everything written,
//! checked when read back. Used for checkpoints (which hold the replay data), run configs
//! and exported actors.
//!
//! - Binary ([`seal_bytes`]): `magic ‖ body ‖ crc32c(magic ‖ body)` (little-endian).
//! - JSON ([`seal_json`]): the object's first key is `"integrity": "crc32c:XXXXXXXX"`, the
//!   CRC of the file without that line; the file stays plain JSON for other tools.
//!
//! Files written before this existed have no checksum and are still read (old run folders
//! resume). A JSON file counts as one only when no trace of the checksum key is in it, so a
//! flipped bit in the key itself is still caught.

use anyhow::{Result, bail};
use crc::{CRC_32_ISCSI, Crc};

const CRC32C: Crc<u32> = Crc::<u32>::new(&CRC_32_ISCSI);

/// The key a sealed JSON object starts with.
pub const JSON_KEY: &str = "integrity";

const TAG: &str = "crc32c:";

/// `magic ‖ body ‖ crc`.
pub fn seal_bytes(magic: &[u8], body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(magic.len() + body.len() + 4);
    out.extend_from_slice(magic);
    out.extend_from_slice(body);
    let crc = CRC32C.checksum(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// The body of a file [`seal_bytes`] wrote with `magic`; `None` when it does not start with
/// `magic` (another format), an error naming `what` when it is damaged.
pub fn open_bytes<'a>(what: &str, bytes: &'a [u8], magic: &[u8]) -> Result<Option<&'a [u8]>> {
    let Some(rest) = bytes.strip_prefix(magic) else {
        return Ok(None);
    };
    if rest.len() < 4 {
        bail!("{what} is damaged (truncated)");
    }
    let (body, tail) = rest.split_at(rest.len() - 4);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    if CRC32C.checksum(&bytes[..bytes.len() - 4]) != stored {
        bail!("{what} is damaged (checksum mismatch)");
    }
    Ok(Some(body))
}

/// `value` (a JSON object) pretty-printed with its checksum as the first key, and a newline.
pub fn seal_json(value: &serde_json::Value) -> Result<String> {
    if !value.is_object() {
        bail!("only JSON objects are sealed");
    }
    let mut v = value.clone();
    if let Some(o) = v.as_object_mut() {
        o.remove(JSON_KEY);
    }
    let mut text = serde_json::to_string_pretty(&v)?;
    text.push('\n');
    let crc = CRC32C.checksum(text.as_bytes());
    let Some(body) = text.strip_prefix('{') else {
        bail!("JSON object without an opening brace");
    };
    let sep = if v.as_object().is_some_and(|o| o.is_empty()) {
        "\n"
    } else {
        ","
    };
    Ok(format!(
        "{{\n  \"{JSON_KEY}\": \"{TAG}{crc:08x}\"{sep}{body}"
    ))
}

/// Whether `text` starts as [`seal_json`] writes (its checksum may still be wrong).
pub fn is_sealed(text: &str) -> bool {
    text.starts_with(&format!("{{\n  \"{JSON_KEY}\": \"{TAG}"))
}

/// Parses a JSON file, checking its checksum when it has one (the key is removed from the
/// value); an error naming `what` when it is damaged.
pub fn open_json(what: &str, text: &str) -> Result<serde_json::Value> {
    let head = format!("{{\n  \"{JSON_KEY}\": \"{TAG}");
    let checked = match text.strip_prefix(head.as_str()) {
        Some(rest) => {
            let hex = rest.get(..8);
            let after = rest.get(8..);
            let (Some(hex), Some(after)) = (hex, after) else {
                bail!("{what} is damaged (truncated checksum)");
            };
            let Ok(stored) = u32::from_str_radix(hex, 16) else {
                bail!("{what} is damaged (unreadable checksum)");
            };
            let original = if let Some(b) = after.strip_prefix("\",") {
                format!("{{{b}")
            } else if let Some(b) = after.strip_prefix("\"\n}") {
                format!("{{}}{b}")
            } else {
                bail!("{what} is damaged (checksum line)");
            };
            if CRC32C.checksum(original.as_bytes()) != stored || !hex.bytes().all(is_lower_hex) {
                bail!("{what} is damaged (checksum mismatch)");
            }
            true
        }
        None => false,
    };
    if !checked && (text.contains(JSON_KEY) || text.contains(TAG)) {
        bail!("{what} is damaged (its checksum line is not intact)");
    }
    let mut v: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| anyhow::anyhow!("{what} is damaged or not JSON ({e})"))?;
    if let Some(o) = v.as_object_mut() {
        o.remove(JSON_KEY);
    }
    Ok(v)
}

fn is_lower_hex(b: u8) -> bool {
    b.is_ascii_digit() || (b'a'..=b'f').contains(&b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_flipped_bit_of_a_sealed_json_file_is_caught() {
        let v = serde_json::json!({"algo": "td3", "env": "rom@0.5", "seed": 3, "lr": 0.001,
                                   "hidden": [64, 64], "nested": {"a": [1.5, -2.0e-7]}});
        let text = seal_json(&v).unwrap();
        assert_eq!(open_json("t", &text).unwrap(), v);
        let bytes = text.as_bytes();
        let mut caught = 0;
        for i in 0..bytes.len() * 8 {
            let mut b = bytes.to_vec();
            b[i / 8] ^= 1 << (i % 8);
            let ok = std::str::from_utf8(&b)
                .ok()
                .and_then(|t| open_json("t", t).ok())
                .is_some_and(|got| got == v);
            assert!(!ok, "bit {i} undetected");
            caught += 1;
        }
        assert_eq!(caught, bytes.len() * 8);
        // Unsealed (older) files are still read.
        assert_eq!(open_json("t", &v.to_string()).unwrap(), v);
        assert_eq!(
            open_json("t", &seal_json(&serde_json::json!({})).unwrap()).unwrap(),
            serde_json::json!({})
        );
    }

    #[test]
    fn every_flipped_bit_of_a_sealed_binary_is_caught() {
        let body: Vec<u8> = (0..300u32).map(|i| (i * 7 % 251) as u8).collect();
        let sealed = seal_bytes(b"magic/2", &body);
        assert_eq!(
            open_bytes("t", &sealed, b"magic/2").unwrap(),
            Some(&body[..])
        );
        for i in 0..sealed.len() * 8 {
            let mut b = sealed.clone();
            b[i / 8] ^= 1 << (i % 8);
            // Either another format (the magic changed) or damaged: never the same body.
            assert!(
                !matches!(open_bytes("t", &b, b"magic/2"), Ok(Some(_))),
                "bit {i} undetected"
            );
        }
        let e = open_bytes("ck", &sealed[..sealed.len() - 1], b"magic/2").unwrap_err();
        assert_eq!(e.to_string(), "ck is damaged (checksum mismatch)");
        assert!(open_bytes("ck", b"magic/", b"magic/2").unwrap().is_none());
    }
}
