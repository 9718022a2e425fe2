//! The float64 tensor of the binary encoding: a msgpack map `{"shape": [d0, d1, ...], "data":
//! bin}` whose `data` holds the `d0 * d1 * ...` values as little-endian IEEE 754 binary64,
//! row-major (numpy: `np.frombuffer(t["data"], "<f8").reshape(t["shape"])`).
//!
//! Readers also take plain msgpack arrays (of numbers, or of arrays of numbers) where a tensor
//! is expected, and a `data` given as an array of numbers, so that a generic msgpack encoder
//! of the JSON body works too; writers always write the tensor form (or, for rows of unequal
//! lengths, which no tensor holds, nested arrays).

use crate::limits;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Little-endian binary64 bytes of `values`.
fn le_bytes(values: impl Iterator<Item = f64>, len: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(len * 8);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// A msgpack `bin`.
struct Bin<'a>(&'a [u8]);

impl Serialize for Bin<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(self.0)
    }
}

fn tensor<S: Serializer>(s: S, shape: &[usize], data: &[u8]) -> Result<S::Ok, S::Error> {
    let mut map = s.serialize_map(Some(2))?;
    map.serialize_entry("shape", shape)?;
    map.serialize_entry("data", &Bin(data))?;
    map.end()
}

/// Writes a slice as a 1-D tensor `{"shape": [n], "data": bin}`.
pub(crate) struct Vector<'a>(pub &'a [f64]);

impl Serialize for Vector<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let data = le_bytes(self.0.iter().copied(), self.0.len());
        tensor(s, &[self.0.len()], &data)
    }
}

/// Writes rows as a 2-D tensor `{"shape": [n, dof], "data": bin}` (`[0, 0]` for no rows);
/// rows of unequal lengths as nested arrays, so that the reader reports their lengths.
pub(crate) struct Matrix<'a>(pub &'a [Vec<f64>]);

impl Serialize for Matrix<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let rows = self.0;
        let dof = rows.first().map_or(0, Vec::len);
        if rows.iter().any(|r| r.len() != dof) {
            return rows.serialize(s);
        }
        let data = le_bytes(rows.iter().flatten().copied(), rows.len() * dof);
        tensor(s, &[rows.len(), dof], &data)
    }
}

/// Values from a bin of little-endian binary64, or from an array of numbers.
struct Data(Vec<f64>);

impl<'de> Deserialize<'de> for Data {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct DataVisitor;
        impl<'de> Visitor<'de> for DataVisitor {
            type Value = Data;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a bin of little-endian float64 values")
            }
            fn visit_bytes<E: de::Error>(self, bytes: &[u8]) -> Result<Data, E> {
                if bytes.len() % 8 != 0 {
                    return Err(E::custom(format!(
                        "a tensor's data holds 8 bytes per float64, got {} bytes",
                        bytes.len()
                    )));
                }
                let values = bytes
                    .chunks_exact(8)
                    .map(|c| {
                        let mut b = [0u8; 8];
                        b.copy_from_slice(c);
                        f64::from_le_bytes(b)
                    })
                    .collect();
                Ok(Data(values))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Data, A::Error> {
                let bounds = limits::current();
                let most = bounds.max_rows.saturating_mul(bounds.max_row_len);
                limits::numbers(seq, most, limits::too_many_rows::<A::Error>).map(Data)
            }
        }
        d.deserialize_any(DataVisitor)
    }
}

/// A tensor read from its map: the shape and the values, their counts checked.
fn read_tensor<'de, A: MapAccess<'de>>(
    mut map: A,
    dims: usize,
) -> Result<(Vec<usize>, Vec<f64>), A::Error> {
    let (mut shape, mut data) = (None::<Vec<usize>>, None::<Data>);
    while let Some(key) = map.next_key::<String>()? {
        match key.as_str() {
            "shape" if shape.is_none() => shape = Some(map.next_value()?),
            "data" if data.is_none() => data = Some(map.next_value()?),
            "shape" | "data" => return Err(de::Error::duplicate_field("shape or data")),
            other => return Err(de::Error::unknown_field(other, &["shape", "data"])),
        }
    }
    let shape = shape.ok_or_else(|| de::Error::missing_field("shape"))?;
    let Data(values) = data.ok_or_else(|| de::Error::missing_field("data"))?;
    if shape.len() != dims {
        return Err(de::Error::custom(format!(
            "expected a tensor of {dims} dimension(s), got shape {shape:?}"
        )));
    }
    let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if count != Some(values.len()) {
        return Err(de::Error::custom(format!(
            "a tensor of shape {shape:?} holds {} float64 values, got {}",
            count.map_or_else(|| "too many".to_string(), |c| c.to_string()),
            values.len()
        )));
    }
    Ok((shape, values))
}

/// A column (one value per configuration): a 1-D tensor, or an array of numbers.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Column(pub Vec<f64>);

impl<'de> Deserialize<'de> for Column {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct ColumnVisitor;
        impl<'de> Visitor<'de> for ColumnVisitor {
            type Value = Column;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a tensor {\"shape\": [n], \"data\": bin} or an array of numbers")
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Column, A::Error> {
                read_tensor(map, 1).map(|(_, values)| Column(values))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Column, A::Error> {
                read_numbers(seq, false).map(Column)
            }
        }
        d.deserialize_any(ColumnVisitor)
    }
}

/// Reads an array of numbers, at most the rows of [`limits`] (a column) or the values of
/// one row (`row`).
fn read_numbers<'de, A: SeqAccess<'de>>(seq: A, row: bool) -> Result<Vec<f64>, A::Error> {
    let bounds = limits::current();
    if row {
        limits::numbers(seq, bounds.max_row_len, limits::row_too_long::<A::Error>)
    } else {
        limits::numbers(seq, bounds.max_rows, limits::too_many_rows::<A::Error>)
    }
}

/// One row of a nested array: a 1-D tensor or an array of numbers, at most
/// [`limits::DecodeLimits::max_row_len`] values.
struct Row(Vec<f64>);

impl<'de> Deserialize<'de> for Row {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct RowVisitor;
        impl<'de> Visitor<'de> for RowVisitor {
            type Value = Row;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a tensor {\"shape\": [dof], \"data\": bin} or an array of numbers")
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Row, A::Error> {
                let max = limits::current().max_row_len;
                let (_, values) = read_tensor(map, 1)?;
                if values.len() > max {
                    return Err(limits::row_too_long(max));
                }
                Ok(Row(values))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Row, A::Error> {
                read_numbers(seq, true).map(Row)
            }
        }
        d.deserialize_any(RowVisitor)
    }
}

/// Rows of equal length (configurations, gradients): a 2-D tensor `[n, dof]`, or an array of
/// arrays of numbers (whose lengths the service checks as for JSON).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Rows(pub Vec<Vec<f64>>);

impl<'de> Deserialize<'de> for Rows {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct RowsVisitor;
        impl<'de> Visitor<'de> for RowsVisitor {
            type Value = Rows;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str(
                    "a tensor {\"shape\": [n, dof], \"data\": bin} or an array of arrays of numbers",
                )
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Rows, A::Error> {
                let (shape, values) = read_tensor(map, 2)?;
                let (n, dof) = (shape[0], shape[1]);
                let bounds = limits::current();
                if n > bounds.max_rows {
                    return Err(limits::too_many_rows(bounds.max_rows));
                }
                if dof > bounds.max_row_len {
                    return Err(limits::row_too_long(bounds.max_row_len));
                }
                if dof == 0 {
                    // no values bound n: refuse rather than allocate n empty rows
                    return match n {
                        0 => Ok(Rows(vec![])),
                        _ => Err(de::Error::custom(format!(
                            "a tensor of shape [{n}, 0]: rows of length 0"
                        ))),
                    };
                }
                Ok(Rows(
                    values.chunks_exact(dof).map(<[f64]>::to_vec).collect(),
                ))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Rows, A::Error> {
                let max = limits::current().max_rows;
                let mut rows =
                    Vec::with_capacity(seq.size_hint().unwrap_or(0).min(max).min(1 << 16));
                while let Some(Row(row)) = seq.next_element::<Row>()? {
                    if rows.len() == max {
                        return Err(limits::too_many_rows(max));
                    }
                    rows.push(row);
                }
                Ok(Rows(rows))
            }
        }
        d.deserialize_any(RowsVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip_rows(rows: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let bytes = rmp_serde::to_vec_named(&Matrix(rows)).unwrap();
        rmp_serde::from_slice::<Rows>(&bytes).unwrap().0
    }

    #[test]
    fn tensors_keep_every_bit() {
        let rows = vec![
            vec![0.1, -0.0, f64::MIN_POSITIVE, 1e308],
            vec![f64::NAN, f64::INFINITY, -1.5, 5e-324],
        ];
        let back = round_trip_rows(&rows);
        let bits =
            |r: &[Vec<f64>]| -> Vec<u64> { r.iter().flatten().map(|v| v.to_bits()).collect() };
        assert_eq!(bits(&back), bits(&rows));
        let column = [1.0, f64::NEG_INFINITY, 3.25];
        let bytes = rmp_serde::to_vec_named(&Vector(&column)).unwrap();
        assert_eq!(
            rmp_serde::from_slice::<Column>(&bytes).unwrap().0[..2],
            column[..2]
        );
        // ragged rows travel as arrays, so that their lengths reach the validation
        assert_eq!(
            round_trip_rows(&[vec![1.0], vec![2.0, 3.0]]),
            vec![vec![1.0], vec![2.0, 3.0]]
        );
        assert_eq!(round_trip_rows(&[]), Vec::<Vec<f64>>::new());
    }

    #[test]
    fn the_wire_form_is_shape_and_little_endian_bin() {
        let bytes = rmp_serde::to_vec_named(&Matrix(&[vec![1.0, 2.0]])).unwrap();
        let mut expected = vec![0x82, 0xa5];
        expected.extend(b"shape");
        expected.extend([0x92, 0x01, 0x02, 0xa4]);
        expected.extend(b"data");
        expected.extend([0xc4, 16]);
        expected.extend(1.0f64.to_le_bytes());
        expected.extend(2.0f64.to_le_bytes());
        assert_eq!(bytes, expected);
    }

    #[test]
    fn arrays_are_read_too() {
        let bytes = rmp_serde::to_vec(&vec![vec![1.0, 2.0], vec![3.0, 4.0]]).unwrap();
        assert_eq!(
            rmp_serde::from_slice::<Rows>(&bytes).unwrap().0,
            vec![vec![1.0, 2.0], vec![3.0, 4.0]]
        );
        // integers are numbers too
        let bytes = rmp_serde::to_vec(&vec![1u8, 2]).unwrap();
        assert_eq!(
            rmp_serde::from_slice::<Column>(&bytes).unwrap().0,
            vec![1.0, 2.0]
        );
    }

    #[test]
    fn wrong_shapes_are_refused() {
        #[derive(Serialize)]
        struct T<'a> {
            shape: Vec<usize>,
            #[serde(with = "bytes")]
            data: &'a [u8],
        }
        mod bytes {
            pub fn serialize<S: serde::Serializer>(b: &&[u8], s: S) -> Result<S::Ok, S::Error> {
                s.serialize_bytes(b)
            }
        }
        let cases: [(Vec<usize>, usize, &str); 5] = [
            (vec![2, 2], 24, "holds 4 float64 values, got 3"),
            (vec![2, 2], 31, "8 bytes per float64"),
            (vec![4], 32, "2 dimension(s)"),
            (vec![1_000_000, 0], 0, "rows of length 0"),
            (vec![usize::MAX, 4], 32, "too many"),
        ];
        for (shape, len, message) in cases {
            let data = vec![0u8; len];
            let bytes = rmp_serde::to_vec_named(&T { shape, data: &data }).unwrap();
            let e = rmp_serde::from_slice::<Rows>(&bytes)
                .unwrap_err()
                .to_string();
            assert!(e.contains(message), "{e} should say {message}");
        }
    }
}
