//! The process image: named, typed signals laid out over an input area and an
//! output area of bytes, the way a fieldbus PDO or a Modbus register map lays
//! them out.
//!
//! This module owns the [`Layout`] (a checked, declarative list of
//! [`Signal`]s), the [`ProcessImage`] (the two byte areas plus typed get/set by
//! name) and their errors ([`LayoutError`], [`ImageError`]). It does not know
//! what any signal means (that is [`crate::device`]) nor how the bytes reach
//! the bus (that is a [`crate::Backend`]).
//!
//! Directions are seen from the controller: *outputs* are written by the
//! controller and sent to the devices, *inputs* come back from the devices.
//! A bool occupies one bit of one byte; `u16` two bytes; `i32` and `f32` four
//! bytes, in the layout's [`ByteOrder`] (little-endian for EtherCAT, big-endian
//! for Modbus registers).
//!
//! ```
//! use devices::process_image::{Direction, Layout, ProcessImage, Signal, SignalKind};
//!
//! let layout = Layout::new(8, 8, [
//!     Signal::new("clamp", SignalKind::Bool, Direction::Output, 0, 0),
//!     Signal::new("force_set_n", SignalKind::F32, Direction::Output, 4, 0),
//!     Signal::new("force_n", SignalKind::F32, Direction::Input, 4, 0),
//! ])?;
//! let mut image = ProcessImage::new(&layout);
//! image.set("clamp", true)?;
//! image.set("force_set_n", 1000.0_f32)?;
//! assert_eq!(image.get::<f32>("force_set_n")?, 1000.0);
//! assert_eq!(image.outputs()[0], 0b1);
//! // Wrong type: a typed error naming the signal.
//! assert!(image.get::<u16>("clamp").is_err());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::HashMap;
use std::fmt;

use serde::{Deserialize, Serialize};

/// Largest input or output area a layout accepts, in bytes.
///
/// Far above any EtherCAT segment or Modbus map this cell uses; it only keeps
/// a corrupt layout file from asking for gigabytes.
pub const MAX_AREA_BYTES: usize = 65_536;

/// The type of a signal's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SignalKind {
    /// One bit of one byte.
    Bool,
    /// Unsigned 16-bit word (one Modbus register).
    U16,
    /// Signed 32-bit integer.
    I32,
    /// IEEE 754 single-precision float.
    F32,
}

impl SignalKind {
    /// Number of bytes the signal spans (a bool spans one byte, of which it
    /// uses one bit).
    pub fn size_bytes(self) -> usize {
        match self {
            SignalKind::Bool => 1,
            SignalKind::U16 => 2,
            SignalKind::I32 | SignalKind::F32 => 4,
        }
    }
}

impl fmt::Display for SignalKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SignalKind::Bool => "bool",
            SignalKind::U16 => "u16",
            SignalKind::I32 => "i32",
            SignalKind::F32 => "f32",
        })
    }
}

/// Which area a signal lives in, seen from the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Device to controller (sensor readings, status bits).
    Input,
    /// Controller to device (commands, setpoints).
    Output,
}

impl fmt::Display for Direction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Direction::Input => "input",
            Direction::Output => "output",
        })
    }
}

/// Byte order of multi-byte signals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ByteOrder {
    /// Least significant byte first (EtherCAT).
    #[default]
    Little,
    /// Most significant byte first (Modbus registers, high word first).
    Big,
}

/// One named signal of a layout: its type, area, byte offset and, for a bool,
/// its bit.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Signal {
    /// Unique name, e.g. `foot1.force_n`.
    pub name: String,
    /// Value type.
    pub kind: SignalKind,
    /// Input or output area.
    pub direction: Direction,
    /// Offset of the first byte in its area.
    pub offset_bytes: usize,
    /// Bit within the byte (0..=7) for a bool; must be 0 for other kinds.
    #[serde(default)]
    pub bit: u8,
}

impl Signal {
    /// A signal from all its fields.
    pub fn new(
        name: impl Into<String>,
        kind: SignalKind,
        direction: Direction,
        offset_bytes: usize,
        bit: u8,
    ) -> Self {
        Signal {
            name: name.into(),
            kind,
            direction,
            offset_bytes,
            bit,
        }
    }

    /// One past the last byte the signal uses, or `None` on overflow.
    fn end(&self) -> Option<usize> {
        self.offset_bytes.checked_add(self.kind.size_bytes())
    }

    /// Bit mask the signal occupies in each of its bytes.
    fn mask(&self) -> u8 {
        match self.kind {
            SignalKind::Bool => 1u8 << (self.bit & 7),
            _ => 0xFF,
        }
    }
}

/// Why a list of signals is not a valid layout.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LayoutError {
    /// A signal has an empty name.
    #[error("a signal at {direction} byte {offset_bytes} has an empty name")]
    EmptyName {
        /// Area of the nameless signal.
        direction: Direction,
        /// Its offset.
        offset_bytes: usize,
    },
    /// Two signals share a name.
    #[error("signal name `{name}` is used twice")]
    DuplicateName {
        /// The repeated name.
        name: String,
    },
    /// An area is larger than [`MAX_AREA_BYTES`].
    #[error("{direction} area of {len} bytes exceeds the maximum of {max}")]
    AreaTooLarge {
        /// The area.
        direction: Direction,
        /// Requested length.
        len: usize,
        /// Maximum accepted.
        max: usize,
    },
    /// A signal does not fit inside its area.
    #[error(
        "signal `{signal}` ({kind} at {direction} byte {offset_bytes}) ends past the \
         {area_len}-byte {direction} area"
    )]
    OutOfBounds {
        /// The signal.
        signal: String,
        /// Its type.
        kind: SignalKind,
        /// Its area.
        direction: Direction,
        /// Its offset.
        offset_bytes: usize,
        /// Length of its area.
        area_len: usize,
    },
    /// A bool's bit is not in 0..=7.
    #[error("signal `{signal}`: bit {bit} is not in 0..=7")]
    BitOutOfRange {
        /// The signal.
        signal: String,
        /// The bit given.
        bit: u8,
    },
    /// A non-bool signal has a non-zero bit.
    #[error("signal `{signal}` is a {kind}, its bit must be 0, got {bit}")]
    BitOnWord {
        /// The signal.
        signal: String,
        /// Its type.
        kind: SignalKind,
        /// The bit given.
        bit: u8,
    },
    /// Two signals use the same bits.
    #[error("signals `{first}` and `{second}` overlap at {direction} byte {byte}")]
    Overlap {
        /// The signal declared first.
        first: String,
        /// The signal declared later.
        second: String,
        /// Their area.
        direction: Direction,
        /// The first byte both use.
        byte: usize,
    },
}

/// Why a get or set on a [`ProcessImage`] (or a lookup in a [`Layout`]) failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    /// No signal by that name in the layout.
    #[error("no signal named `{name}` in the layout")]
    UnknownSignal {
        /// The name asked for.
        name: String,
    },
    /// The signal has another type than the one asked for.
    #[error("signal `{signal}` is a {declared}, not a {requested}")]
    TypeMismatch {
        /// The signal.
        signal: String,
        /// Its type in the layout.
        declared: SignalKind,
        /// The type asked for.
        requested: SignalKind,
    },
    /// The signal is in the other area than the operation needs (for example
    /// the controller setting an input).
    #[error("signal `{signal}` is an {declared}, the operation needs an {required}")]
    WrongDirection {
        /// The signal.
        signal: String,
        /// Its area in the layout.
        declared: Direction,
        /// The area the operation works on.
        required: Direction,
    },
}

/// A checked layout: signals that fit their areas, do not overlap and have
/// unique names.
///
/// Built only through [`Layout::new`] (or deserialised through the same
/// checks), so a [`ProcessImage`] over it can never index out of its areas.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "LayoutSpec", into = "LayoutSpec")]
pub struct Layout {
    signals: Vec<Signal>,
    index: HashMap<String, usize>,
    input_bytes: usize,
    output_bytes: usize,
    byte_order: ByteOrder,
}

/// The serialised form of a [`Layout`]: what a layout file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayoutSpec {
    /// Length of the input area in bytes.
    pub input_bytes: usize,
    /// Length of the output area in bytes.
    pub output_bytes: usize,
    /// Byte order of multi-byte signals.
    #[serde(default)]
    pub byte_order: ByteOrder,
    /// The signals.
    pub signals: Vec<Signal>,
}

impl TryFrom<LayoutSpec> for Layout {
    type Error = LayoutError;
    fn try_from(spec: LayoutSpec) -> Result<Self, Self::Error> {
        Ok(
            Layout::new(spec.input_bytes, spec.output_bytes, spec.signals)?
                .with_byte_order(spec.byte_order),
        )
    }
}

impl From<Layout> for LayoutSpec {
    fn from(layout: Layout) -> Self {
        LayoutSpec {
            input_bytes: layout.input_bytes,
            output_bytes: layout.output_bytes,
            byte_order: layout.byte_order,
            signals: layout.signals,
        }
    }
}

impl Layout {
    /// Checks `signals` against an input area of `input_bytes` and an output
    /// area of `output_bytes`: names non-empty and unique, every signal inside
    /// its area, bool bits in 0..=7 (0 for other kinds), no two signals
    /// sharing a bit. Byte order is little-endian; see
    /// [`Layout::with_byte_order`].
    pub fn new(
        input_bytes: usize,
        output_bytes: usize,
        signals: impl IntoIterator<Item = Signal>,
    ) -> Result<Self, LayoutError> {
        for (direction, len) in [
            (Direction::Input, input_bytes),
            (Direction::Output, output_bytes),
        ] {
            if len > MAX_AREA_BYTES {
                return Err(LayoutError::AreaTooLarge {
                    direction,
                    len,
                    max: MAX_AREA_BYTES,
                });
            }
        }
        let signals: Vec<Signal> = signals.into_iter().collect();
        let mut index = HashMap::with_capacity(signals.len());
        // Per byte of each area: the bits used and, per bit, who uses them.
        let mut owner_in: Vec<[Option<usize>; 8]> = vec![[None; 8]; input_bytes];
        let mut owner_out: Vec<[Option<usize>; 8]> = vec![[None; 8]; output_bytes];
        for (i, s) in signals.iter().enumerate() {
            if s.name.is_empty() {
                return Err(LayoutError::EmptyName {
                    direction: s.direction,
                    offset_bytes: s.offset_bytes,
                });
            }
            if index.insert(s.name.clone(), i).is_some() {
                return Err(LayoutError::DuplicateName {
                    name: s.name.clone(),
                });
            }
            match s.kind {
                SignalKind::Bool if s.bit > 7 => {
                    return Err(LayoutError::BitOutOfRange {
                        signal: s.name.clone(),
                        bit: s.bit,
                    });
                }
                SignalKind::Bool => {}
                kind if s.bit != 0 => {
                    return Err(LayoutError::BitOnWord {
                        signal: s.name.clone(),
                        kind,
                        bit: s.bit,
                    });
                }
                _ => {}
            }
            let (owners, area_len) = match s.direction {
                Direction::Input => (&mut owner_in, input_bytes),
                Direction::Output => (&mut owner_out, output_bytes),
            };
            let out_of_bounds = || LayoutError::OutOfBounds {
                signal: s.name.clone(),
                kind: s.kind,
                direction: s.direction,
                offset_bytes: s.offset_bytes,
                area_len,
            };
            let end = s.end().ok_or_else(out_of_bounds)?;
            let bytes = owners
                .get_mut(s.offset_bytes..end)
                .ok_or_else(out_of_bounds)?;
            let mask = s.mask();
            for (k, byte) in bytes.iter_mut().enumerate() {
                for (b, owner) in byte.iter_mut().enumerate() {
                    if mask & (1 << b) == 0 {
                        continue;
                    }
                    if let Some(first) = *owner {
                        return Err(LayoutError::Overlap {
                            first: signals
                                .get(first)
                                .map(|f| f.name.clone())
                                .unwrap_or_default(),
                            second: s.name.clone(),
                            direction: s.direction,
                            byte: s.offset_bytes + k,
                        });
                    }
                    *owner = Some(i);
                }
            }
        }
        Ok(Layout {
            signals,
            index,
            input_bytes,
            output_bytes,
            byte_order: ByteOrder::Little,
        })
    }

    /// The same layout with multi-byte signals in `order`.
    pub fn with_byte_order(mut self, order: ByteOrder) -> Self {
        self.byte_order = order;
        self
    }

    /// Byte order of multi-byte signals.
    pub fn byte_order(&self) -> ByteOrder {
        self.byte_order
    }

    /// Length of the input area in bytes.
    pub fn input_bytes(&self) -> usize {
        self.input_bytes
    }

    /// Length of the output area in bytes.
    pub fn output_bytes(&self) -> usize {
        self.output_bytes
    }

    /// All signals, in declaration order.
    pub fn signals(&self) -> &[Signal] {
        &self.signals
    }

    /// The signal called `name`, if any.
    pub fn signal(&self, name: &str) -> Option<&Signal> {
        self.index.get(name).and_then(|&i| self.signals.get(i))
    }

    /// The signal called `name`, checked to be of `kind` in `direction`; how
    /// a device checks at construction that the layout carries what it needs.
    pub fn require(
        &self,
        name: &str,
        kind: SignalKind,
        direction: Direction,
    ) -> Result<&Signal, ImageError> {
        let s = self.signal(name).ok_or_else(|| ImageError::UnknownSignal {
            name: name.to_owned(),
        })?;
        if s.kind != kind {
            return Err(ImageError::TypeMismatch {
                signal: name.to_owned(),
                declared: s.kind,
                requested: kind,
            });
        }
        if s.direction != direction {
            return Err(ImageError::WrongDirection {
                signal: name.to_owned(),
                declared: s.direction,
                required: direction,
            });
        }
        Ok(s)
    }
}

/// A signal's value, whatever its type.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Value {
    /// A bool signal's value.
    Bool(bool),
    /// A `u16` signal's value.
    U16(u16),
    /// An `i32` signal's value.
    I32(i32),
    /// An `f32` signal's value.
    F32(f32),
}

impl Value {
    /// The type of this value.
    pub fn kind(&self) -> SignalKind {
        match self {
            Value::Bool(_) => SignalKind::Bool,
            Value::U16(_) => SignalKind::U16,
            Value::I32(_) => SignalKind::I32,
            Value::F32(_) => SignalKind::F32,
        }
    }
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for bool {}
    impl Sealed for u16 {}
    impl Sealed for i32 {}
    impl Sealed for f32 {}
}

/// A Rust type a signal can hold: `bool`, `u16`, `i32` or `f32`. Sealed.
pub trait SignalType: Copy + sealed::Sealed {
    /// The signal kind this type reads and writes.
    const KIND: SignalKind;
    /// Wraps the value.
    fn into_value(self) -> Value;
    /// Unwraps a value of this type, `None` for another type.
    fn from_value(value: Value) -> Option<Self>;
}

impl SignalType for bool {
    const KIND: SignalKind = SignalKind::Bool;
    fn into_value(self) -> Value {
        Value::Bool(self)
    }
    fn from_value(value: Value) -> Option<Self> {
        match value {
            Value::Bool(v) => Some(v),
            _ => None,
        }
    }
}

impl SignalType for u16 {
    const KIND: SignalKind = SignalKind::U16;
    fn into_value(self) -> Value {
        Value::U16(self)
    }
    fn from_value(value: Value) -> Option<Self> {
        match value {
            Value::U16(v) => Some(v),
            _ => None,
        }
    }
}

impl SignalType for i32 {
    const KIND: SignalKind = SignalKind::I32;
    fn into_value(self) -> Value {
        Value::I32(self)
    }
    fn from_value(value: Value) -> Option<Self> {
        match value {
            Value::I32(v) => Some(v),
            _ => None,
        }
    }
}

impl SignalType for f32 {
    const KIND: SignalKind = SignalKind::F32;
    fn into_value(self) -> Value {
        Value::F32(self)
    }
    fn from_value(value: Value) -> Option<Self> {
        match value {
            Value::F32(v) => Some(v),
            _ => None,
        }
    }
}

/// The two byte areas of a [`Layout`], with typed access by signal name.
///
/// The controller side [`set`](ProcessImage::set)s outputs and
/// [`get`](ProcessImage::get)s either area; a bus backend copies
/// [`outputs`](ProcessImage::outputs) to the wire and the wire into
/// [`inputs_mut`](ProcessImage::inputs_mut). A simulator, standing on the
/// device side, writes inputs with [`set_input`](ProcessImage::set_input).
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessImage {
    layout: Layout,
    inputs: Vec<u8>,
    outputs: Vec<u8>,
}

impl ProcessImage {
    /// A zeroed image over `layout`.
    pub fn new(layout: &Layout) -> Self {
        ProcessImage {
            layout: layout.clone(),
            inputs: vec![0; layout.input_bytes],
            outputs: vec![0; layout.output_bytes],
        }
    }

    /// The layout the image is built on.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The input area, as the last bus cycle left it.
    pub fn inputs(&self) -> &[u8] {
        &self.inputs
    }

    /// The output area, as the next bus cycle will send it.
    pub fn outputs(&self) -> &[u8] {
        &self.outputs
    }

    /// The input area, for a backend to fill.
    pub fn inputs_mut(&mut self) -> &mut [u8] {
        &mut self.inputs
    }

    /// The output area as raw bytes, for a simulator to receive into.
    pub fn outputs_mut(&mut self) -> &mut [u8] {
        &mut self.outputs
    }

    /// Both areas at once, outputs to send and inputs to fill: what one bus
    /// exchange needs.
    pub fn exchange_areas(&mut self) -> (&[u8], &mut [u8]) {
        (&self.outputs, &mut self.inputs)
    }

    /// Sets every output to zero (all commands off, setpoints zero).
    pub fn clear_outputs(&mut self) {
        self.outputs.fill(0);
    }

    fn lookup(&self, name: &str) -> Result<&Signal, ImageError> {
        self.layout
            .signal(name)
            .ok_or_else(|| ImageError::UnknownSignal {
                name: name.to_owned(),
            })
    }

    /// The value of signal `name`, input or output, whatever its type.
    pub fn value(&self, name: &str) -> Result<Value, ImageError> {
        let s = self.lookup(name)?;
        let area = match s.direction {
            Direction::Input => &self.inputs,
            Direction::Output => &self.outputs,
        };
        Ok(decode(area, s, self.layout.byte_order))
    }

    /// The value of signal `name` as a `T`; a [`ImageError::TypeMismatch`]
    /// naming the signal if it is of another type.
    pub fn get<T: SignalType>(&self, name: &str) -> Result<T, ImageError> {
        let s = self.lookup(name)?;
        if s.kind != T::KIND {
            return Err(ImageError::TypeMismatch {
                signal: name.to_owned(),
                declared: s.kind,
                requested: T::KIND,
            });
        }
        let value = self.value(name)?;
        T::from_value(value).ok_or_else(|| ImageError::TypeMismatch {
            signal: name.to_owned(),
            declared: value.kind(),
            requested: T::KIND,
        })
    }

    /// Sets output `name`; an error if it is an input or of another type.
    pub fn set<T: SignalType>(&mut self, name: &str, value: T) -> Result<(), ImageError> {
        self.set_value(name, value.into_value())
    }

    /// Sets output `name` from a [`Value`] of the signal's type.
    pub fn set_value(&mut self, name: &str, value: Value) -> Result<(), ImageError> {
        self.write(name, value, Direction::Output)
    }

    /// Sets input `name`: the device side of the image, for simulators and
    /// tests. The controller never calls this.
    pub fn set_input<T: SignalType>(&mut self, name: &str, value: T) -> Result<(), ImageError> {
        self.write(name, value.into_value(), Direction::Input)
    }

    /// Sets input `name` from a [`Value`] of the signal's type: the device
    /// side of the image, for simulators and for backends that decode the
    /// wire signal by signal (a mapped Modbus server).
    pub fn set_input_value(&mut self, name: &str, value: Value) -> Result<(), ImageError> {
        self.write(name, value, Direction::Input)
    }

    fn write(&mut self, name: &str, value: Value, required: Direction) -> Result<(), ImageError> {
        let order = self.layout.byte_order;
        let s = self.lookup(name)?.clone();
        if s.kind != value.kind() {
            return Err(ImageError::TypeMismatch {
                signal: s.name,
                declared: s.kind,
                requested: value.kind(),
            });
        }
        if s.direction != required {
            return Err(ImageError::WrongDirection {
                signal: s.name,
                declared: s.direction,
                required,
            });
        }
        let area = match s.direction {
            Direction::Input => &mut self.inputs,
            Direction::Output => &mut self.outputs,
        };
        encode(area, &s, order, value);
        Ok(())
    }
}

/// Reads `s` from `area`. The layout guarantees `s` fits; should it not, the
/// missing bytes read as zero rather than panicking.
fn decode(area: &[u8], s: &Signal, order: ByteOrder) -> Value {
    let mut raw = [0u8; 4];
    let n = s.kind.size_bytes();
    if let (Some(src), Some(dst)) = (
        area.get(s.offset_bytes..s.offset_bytes.saturating_add(n)),
        raw.get_mut(..n),
    ) {
        dst.copy_from_slice(src);
    }
    let [b0, b1, b2, b3] = raw;
    match (s.kind, order) {
        (SignalKind::Bool, _) => Value::Bool(b0 & s.mask() != 0),
        (SignalKind::U16, ByteOrder::Little) => Value::U16(u16::from_le_bytes([b0, b1])),
        (SignalKind::U16, ByteOrder::Big) => Value::U16(u16::from_be_bytes([b0, b1])),
        (SignalKind::I32, ByteOrder::Little) => Value::I32(i32::from_le_bytes(raw)),
        (SignalKind::I32, ByteOrder::Big) => Value::I32(i32::from_be_bytes(raw)),
        (SignalKind::F32, ByteOrder::Little) => Value::F32(f32::from_le_bytes([b0, b1, b2, b3])),
        (SignalKind::F32, ByteOrder::Big) => Value::F32(f32::from_be_bytes(raw)),
    }
}

/// Writes `value` (already checked to be of `s.kind`) into `area`.
fn encode(area: &mut [u8], s: &Signal, order: ByteOrder, value: Value) {
    let mut raw = [0u8; 4];
    let n = s.kind.size_bytes();
    match (value, order) {
        (Value::Bool(v), _) => {
            if let Some(byte) = area.get_mut(s.offset_bytes) {
                if v {
                    *byte |= s.mask();
                } else {
                    *byte &= !s.mask();
                }
            }
            return;
        }
        (Value::U16(v), ByteOrder::Little) => raw[..2].copy_from_slice(&v.to_le_bytes()),
        (Value::U16(v), ByteOrder::Big) => raw[..2].copy_from_slice(&v.to_be_bytes()),
        (Value::I32(v), ByteOrder::Little) => raw = v.to_le_bytes(),
        (Value::I32(v), ByteOrder::Big) => raw = v.to_be_bytes(),
        (Value::F32(v), ByteOrder::Little) => raw = v.to_le_bytes(),
        (Value::F32(v), ByteOrder::Big) => raw = v.to_be_bytes(),
    }
    if let (Some(dst), Some(src)) = (
        area.get_mut(s.offset_bytes..s.offset_bytes.saturating_add(n)),
        raw.get(..n),
    ) {
        dst.copy_from_slice(src);
    }
}
