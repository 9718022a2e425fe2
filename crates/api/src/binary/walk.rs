//! One pass over a msgpack value before it is decoded: its extent (so that bytes after it
//! are refused, and a JSON body sent as msgpack is malformed rather than a number), and its
//! map keys, which must be strings as in JSON (serde would also take a `bin` key for a field
//! name). Truncation, the reserved marker and nesting deeper than [`MAX_DEPTH`] are
//! malformed; a key that is not a string is an invalid body.

use super::DecodeError;

/// The deepest nesting read (rmp-serde's own limit is deeper).
pub const MAX_DEPTH: usize = 256;

fn truncated() -> DecodeError {
    DecodeError::Malformed("the body ends inside a value".into())
}

/// `n` bytes at `at`, big-endian, as a length.
fn length(bytes: &[u8], at: usize, n: usize) -> Result<usize, DecodeError> {
    let slice = bytes.get(at..at + n).ok_or_else(truncated)?;
    Ok(slice.iter().fold(0usize, |a, &b| (a << 8) | usize::from(b)))
}

/// What follows a marker: a length field of `head` bytes, then `payload` bytes (read from
/// the length field when `sized`), then `children` values (a map's: keys and values).
struct Shape {
    head: usize,
    payload: usize,
    sized: bool,
    children: usize,
    map: bool,
    string: bool,
}

fn fixed(payload: usize) -> Shape {
    Shape {
        head: 0,
        payload,
        sized: false,
        children: 0,
        map: false,
        string: false,
    }
}

fn shape(bytes: &[u8], marker: u8, at: usize) -> Result<Shape, DecodeError> {
    let sized = |n: usize, string: bool| Shape {
        head: n,
        payload: 0,
        sized: true,
        children: 0,
        map: false,
        string,
    };
    let container = |head: usize, children: usize, map: bool| Shape {
        head,
        payload: 0,
        sized: false,
        children,
        map,
        string: false,
    };
    Ok(match marker {
        0x00..=0x7f | 0xe0..=0xff | 0xc0 | 0xc2 | 0xc3 => fixed(0),
        0x80..=0x8f => container(0, usize::from(marker & 0x0f), true),
        0x90..=0x9f => container(0, usize::from(marker & 0x0f), false),
        0xa0..=0xbf => Shape {
            string: true,
            ..fixed(usize::from(marker & 0x1f))
        },
        0xc4 => sized(1, false),
        0xc5 => sized(2, false),
        0xc6 => sized(4, false),
        // ext: a length, a type byte, the data
        0xc7 => Shape {
            head: 1,
            payload: length(bytes, at, 1)? + 1,
            ..fixed(0)
        },
        0xc8 => Shape {
            head: 2,
            payload: length(bytes, at, 2)? + 1,
            ..fixed(0)
        },
        0xc9 => Shape {
            head: 4,
            payload: length(bytes, at, 4)? + 1,
            ..fixed(0)
        },
        0xca | 0xce | 0xd2 => fixed(4),
        0xcb | 0xcf | 0xd3 => fixed(8),
        0xcc | 0xd0 => fixed(1),
        0xcd | 0xd1 => fixed(2),
        0xd4 => fixed(2),
        0xd5 => fixed(3),
        0xd6 => fixed(5),
        0xd7 => fixed(9),
        0xd8 => fixed(17),
        0xd9 => sized(1, true),
        0xda => sized(2, true),
        0xdb => sized(4, true),
        0xdc => container(2, length(bytes, at, 2)?, false),
        0xdd => container(4, length(bytes, at, 4)?, false),
        0xde => container(2, length(bytes, at, 2)?, true),
        0xdf => container(4, length(bytes, at, 4)?, true),
        0xc1 => return Err(DecodeError::Malformed("the reserved marker 0xc1".into())),
    })
}

/// The offset just after the value at `at`; `key`: the value is a map key.
fn walk(bytes: &[u8], at: usize, depth: usize, key: bool) -> Result<usize, DecodeError> {
    if depth > MAX_DEPTH {
        return Err(DecodeError::Malformed(format!(
            "values nested more than {MAX_DEPTH} deep"
        )));
    }
    let marker = *bytes.get(at).ok_or_else(truncated)?;
    let shape = shape(bytes, marker, at + 1)?;
    if key && !shape.string {
        return Err(DecodeError::Invalid(
            "every map key must be a string".into(),
        ));
    }
    let payload = if shape.sized {
        length(bytes, at + 1, shape.head)?
    } else {
        shape.payload
    };
    let mut next = (at + 1 + shape.head)
        .checked_add(payload)
        .filter(|&end| end <= bytes.len())
        .ok_or_else(truncated)?;
    let values = if shape.map {
        shape.children.checked_mul(2).ok_or_else(truncated)?
    } else {
        shape.children
    };
    for i in 0..values {
        next = walk(bytes, next, depth + 1, shape.map && i % 2 == 0)?;
    }
    Ok(next)
}

/// The offset just after the value that starts at `at`.
pub fn value(bytes: &[u8], at: usize, depth: usize) -> Result<usize, DecodeError> {
    walk(bytes, at, depth, false)
}
