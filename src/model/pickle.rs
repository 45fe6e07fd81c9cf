//! A safe reader for the pickle streams inside PyTorch `.pth` files.
//!
//! `torch.save` writes a pickle (protocol 2 by default) whose objects are
//! rebuilt in Python by calling functions and classes named in the stream
//! (`torch._utils._rebuild_tensor_v2`, `collections.OrderedDict`, Lightning's
//! `AttributeDict`, optimizer classes, ...). Executing them is neither possible
//! here nor safe, so this module runs a pickle virtual machine that only
//! *describes*: a class reference stays a [`Value::Global`], and calling it
//! (REDUCE / NEWOBJ) yields an opaque [`Object`] that keeps its constructor
//! arguments and whatever later opcodes add to it (dict items, list elements,
//! BUILD state). Dict-like classes thus still show their contents.
//!
//! Values live in an arena and refer to each other by [`NodeId`], so the memo
//! shares objects exactly as Python does: a dict memoized while empty and
//! filled afterwards is seen filled wherever it is referenced.
use std::collections::HashMap;

/// Index of a value in a [`Pickle`]'s arena.
pub type NodeId = usize;

/// One value of the pickle's object graph.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<NodeId>),
    /// A list; sets and frozensets are read as lists too (in stream order).
    List(Vec<NodeId>),
    /// Items in insertion order; when a key repeats, the later item wins (see [`Pickle::lookup`]).
    Dict(Vec<(NodeId, NodeId)>),
    /// A reference to a class or function (GLOBAL / STACK_GLOBAL), never resolved.
    Global {
        module: String,
        name: String,
    },
    /// The result of calling something (REDUCE / NEWOBJ), never executed.
    Object(Object),
    /// A persistent id (BINPERSID): in torch files, the record of a storage kept outside the pickle.
    PersistentId(NodeId),
}

/// An opaque instance: what was called, with what, and what was added to it afterwards.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// The callable, usually a [`Value::Global`].
    pub class: NodeId,
    /// The positional arguments (a tuple).
    pub args: NodeId,
    /// Keyword arguments of NEWOBJ_EX.
    pub kwargs: Option<NodeId>,
    /// The state given by BUILD (Python's `__setstate__` / `__dict__` update).
    pub state: Option<NodeId>,
    /// Items set by SETITEM(S): the contents of dict subclasses (OrderedDict, AttributeDict).
    pub items: Vec<(NodeId, NodeId)>,
    /// Elements added by APPEND(S): the contents of list subclasses.
    pub elements: Vec<NodeId>,
}

/// Why a pickle stream could not be read.
#[derive(Debug, thiserror::Error)]
pub enum PickleError {
    #[error("pickle ends early at byte {offset} (truncated stream)")]
    Truncated { offset: usize },
    #[error("unsupported pickle opcode 0x{opcode:02x} at byte {offset}")]
    UnknownOpcode { offset: usize, opcode: u8 },
    #[error("malformed pickle at byte {offset}: {reason}")]
    Malformed { offset: usize, reason: String },
}

/// A parsed pickle: the arena of values and the root object.
#[derive(Debug)]
pub struct Pickle {
    nodes: Vec<Value>,
    root: NodeId,
}

impl Pickle {
    /// Runs the describing VM over `bytes` up to the STOP opcode.
    pub fn parse(bytes: &[u8]) -> Result<Pickle, PickleError> {
        Machine::new(bytes).run()
    }

    /// The object the pickle stands for.
    pub fn root(&self) -> NodeId {
        self.root
    }

    /// The value at `id` (ids come from this pickle, so they are always valid).
    pub fn get(&self, id: NodeId) -> &Value {
        &self.nodes[id]
    }

    pub fn as_str(&self, id: NodeId) -> Option<&str> {
        match self.get(id) {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_int(&self, id: NodeId) -> Option<i64> {
        match self.get(id) {
            Value::Int(i) => Some(*i),
            _ => None,
        }
    }

    /// The elements of a tuple or a list.
    pub fn sequence(&self, id: NodeId) -> Option<&[NodeId]> {
        match self.get(id) {
            Value::Tuple(v) | Value::List(v) => Some(v),
            _ => None,
        }
    }

    /// The items of a dict or of a dict-like object (an OrderedDict, an AttributeDict, ...).
    /// An object counts as dict-like when items were set on it, or when it was
    /// made by a call without arguments and nothing was added to it (an empty container).
    pub fn items(&self, id: NodeId) -> Option<&[(NodeId, NodeId)]> {
        match self.get(id) {
            Value::Dict(items) => Some(items),
            Value::Object(o) if !o.items.is_empty() => Some(&o.items),
            Value::Object(o) if o.elements.is_empty() && self.sequence(o.args).is_some_and(|a| a.is_empty()) => Some(&o.items),
            _ => None,
        }
    }

    /// The value under string key `key` of a dict-like value; the last assignment wins, as in Python.
    pub fn lookup(&self, id: NodeId, key: &str) -> Option<NodeId> {
        self.items(id)?.iter().rev().find(|(k, _)| self.as_str(*k) == Some(key)).map(|(_, v)| *v)
    }

    /// `(module, name)` of a class or function reference.
    pub fn global(&self, id: NodeId) -> Option<(&str, &str)> {
        match self.get(id) {
            Value::Global { module, name } => Some((module, name)),
            _ => None,
        }
    }

    /// For an object made by calling a named callable: `(module, name, object)`.
    pub fn call(&self, id: NodeId) -> Option<(&str, &str, &Object)> {
        match self.get(id) {
            Value::Object(o) => {
                let (module, name) = self.global(o.class)?;
                Some((module, name, o))
            }
            _ => None,
        }
    }
}

/// A slot of the VM stack: a value or a MARK.
#[derive(Debug, Clone, Copy)]
enum Slot {
    Mark,
    Node(NodeId),
}

/// The opcodes the VM understands, named as in CPython's `pickletools`.
mod opcodes {
    pub const MARK: u8 = b'(';
    pub const STOP: u8 = b'.';
    pub const POP: u8 = b'0';
    pub const POP_MARK: u8 = b'1';
    pub const DUP: u8 = b'2';
    pub const BINBYTES: u8 = b'B';
    pub const SHORT_BINBYTES: u8 = b'C';
    pub const BINFLOAT: u8 = b'G';
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const BININT2: u8 = b'M';
    pub const NONE: u8 = b'N';
    pub const BINPERSID: u8 = b'Q';
    pub const REDUCE: u8 = b'R';
    pub const BINUNICODE: u8 = b'X';
    pub const EMPTY_LIST: u8 = b']';
    pub const APPEND: u8 = b'a';
    pub const BUILD: u8 = b'b';
    pub const GLOBAL: u8 = b'c';
    pub const DICT: u8 = b'd';
    pub const APPENDS: u8 = b'e';
    pub const BINGET: u8 = b'h';
    pub const LONG_BINGET: u8 = b'j';
    pub const LIST: u8 = b'l';
    pub const BINPUT: u8 = b'q';
    pub const LONG_BINPUT: u8 = b'r';
    pub const SETITEM: u8 = b's';
    pub const TUPLE: u8 = b't';
    pub const SETITEMS: u8 = b'u';
    pub const EMPTY_DICT: u8 = b'}';
    pub const EMPTY_TUPLE: u8 = b')';
    pub const PROTO: u8 = 0x80;
    pub const NEWOBJ: u8 = 0x81;
    pub const TUPLE1: u8 = 0x85;
    pub const TUPLE2: u8 = 0x86;
    pub const TUPLE3: u8 = 0x87;
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const LONG1: u8 = 0x8a;
    pub const LONG4: u8 = 0x8b;
    pub const SHORT_BINUNICODE: u8 = 0x8c;
    pub const BINUNICODE8: u8 = 0x8d;
    pub const BINBYTES8: u8 = 0x8e;
    pub const EMPTY_SET: u8 = 0x8f;
    pub const ADDITEMS: u8 = 0x90;
    pub const FROZENSET: u8 = 0x91;
    pub const NEWOBJ_EX: u8 = 0x92;
    pub const STACK_GLOBAL: u8 = 0x93;
    pub const MEMOIZE: u8 = 0x94;
    pub const FRAME: u8 = 0x95;
    pub const BYTEARRAY8: u8 = 0x96;
}

/// The pickle virtual machine: a byte cursor, a stack, a memo and the arena it fills.
struct Machine<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// Position of the opcode being executed, for error messages.
    op_start: usize,
    stack: Vec<Slot>,
    memo: HashMap<u32, NodeId>,
    nodes: Vec<Value>,
}

impl<'a> Machine<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Machine { bytes, pos: 0, op_start: 0, stack: Vec::new(), memo: HashMap::new(), nodes: Vec::new() }
    }

    fn run(mut self) -> Result<Pickle, PickleError> {
        loop {
            self.op_start = self.pos;
            let opcode = self.u8()?;
            if opcode == opcodes::STOP {
                let root = self.pop()?;
                return Ok(Pickle { nodes: self.nodes, root });
            }
            self.step(opcode)?;
        }
    }

    /// Executes one opcode (all the binary ones of protocols 2 to 5 except out-of-band buffers).
    fn step(&mut self, opcode: u8) -> Result<(), PickleError> {
        use opcodes::*;
        match opcode {
            PROTO => drop(self.u8()?),
            FRAME => drop(self.take(8)?), // a framing hint only
            MARK => self.stack.push(Slot::Mark),
            POP => drop(self.pop()?),
            POP_MARK => drop(self.pop_to_mark()?),
            DUP => {
                let top = self.peek()?;
                self.stack.push(Slot::Node(top));
            }
            NONE => self.push(Value::None),
            NEWTRUE => self.push(Value::Bool(true)),
            NEWFALSE => self.push(Value::Bool(false)),
            BININT => {
                let v = i32::from_le_bytes(self.array()?);
                self.push(Value::Int(v.into()))
            }
            BININT1 => {
                let v = self.u8()?;
                self.push(Value::Int(v.into()))
            }
            BININT2 => {
                let v = u16::from_le_bytes(self.array()?);
                self.push(Value::Int(v.into()))
            }
            LONG1 => {
                let n = usize::from(self.u8()?);
                self.long(n)?
            }
            LONG4 => {
                let n = self.len32()?;
                self.long(n)?
            }
            // Big-endian, unlike every integer opcode.
            BINFLOAT => {
                let v = f64::from_be_bytes(self.array()?);
                self.push(Value::Float(v))
            }
            SHORT_BINUNICODE => {
                let n = usize::from(self.u8()?);
                self.string(n)?
            }
            BINUNICODE => {
                let n = self.len32()?;
                self.string(n)?
            }
            BINUNICODE8 => {
                let n = self.len64()?;
                self.string(n)?
            }
            SHORT_BINBYTES => {
                let n = usize::from(self.u8()?);
                self.bytes_value(n)?
            }
            BINBYTES => {
                let n = self.len32()?;
                self.bytes_value(n)?
            }
            BINBYTES8 | BYTEARRAY8 => {
                let n = self.len64()?;
                self.bytes_value(n)?
            }
            EMPTY_TUPLE => self.push(Value::Tuple(Vec::new())),
            TUPLE => {
                let v = self.pop_to_mark()?;
                self.push(Value::Tuple(v))
            }
            TUPLE1 | TUPLE2 | TUPLE3 => {
                let v = self.pop_n(usize::from(opcode - TUPLE1) + 1)?;
                self.push(Value::Tuple(v))
            }
            EMPTY_LIST | EMPTY_SET => self.push(Value::List(Vec::new())),
            LIST | FROZENSET => {
                let v = self.pop_to_mark()?;
                self.push(Value::List(v))
            }
            APPEND => {
                let v = self.pop()?;
                self.append(vec![v])?
            }
            APPENDS | ADDITEMS => {
                let v = self.pop_to_mark()?;
                self.append(v)?
            }
            EMPTY_DICT => self.push(Value::Dict(Vec::new())),
            DICT => {
                let v = self.pop_to_mark()?;
                let items = self.pairs(v)?;
                self.push(Value::Dict(items))
            }
            SETITEM => {
                let v = self.pop_n(2)?;
                let items = self.pairs(v)?;
                self.set_items(items)?
            }
            SETITEMS => {
                let v = self.pop_to_mark()?;
                let items = self.pairs(v)?;
                self.set_items(items)?
            }
            GLOBAL => {
                let module = self.line()?;
                let name = self.line()?;
                self.push(Value::Global { module, name })
            }
            STACK_GLOBAL => {
                let name = self.pop_str()?;
                let module = self.pop_str()?;
                self.push(Value::Global { module, name })
            }
            REDUCE | NEWOBJ => {
                let args = self.pop()?;
                let class = self.pop()?;
                self.push_object(class, args, None)
            }
            NEWOBJ_EX => {
                let kwargs = self.pop()?;
                let args = self.pop()?;
                let class = self.pop()?;
                self.push_object(class, args, Some(kwargs))
            }
            BUILD => {
                let state = self.pop()?;
                self.build(state)?
            }
            BINPERSID => {
                let id = self.pop()?;
                self.push(Value::PersistentId(id))
            }
            BINPUT => {
                let i = self.u8()?;
                self.memo_put(i.into())?
            }
            LONG_BINPUT => {
                let i = u32::from_le_bytes(self.array()?);
                self.memo_put(i)?
            }
            MEMOIZE => {
                let i = u32::try_from(self.memo.len()).map_err(|_| self.malformed("memo too large"))?;
                self.memo_put(i)?
            }
            BINGET => {
                let i = self.u8()?;
                self.memo_get(i.into())?
            }
            LONG_BINGET => {
                let i = u32::from_le_bytes(self.array()?);
                self.memo_get(i)?
            }
            opcode => return Err(PickleError::UnknownOpcode { offset: self.op_start, opcode }),
        }
        Ok(())
    }

    // ---- reading the byte stream ----

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&end| end <= self.bytes.len());
        let end = end.ok_or(PickleError::Truncated { offset: self.bytes.len() })?;
        let slice = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(slice)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], PickleError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn len32(&mut self) -> Result<usize, PickleError> {
        Ok(u32::from_le_bytes(self.array()?) as usize)
    }

    fn len64(&mut self) -> Result<usize, PickleError> {
        let n = u64::from_le_bytes(self.array()?);
        usize::try_from(n).map_err(|_| PickleError::Truncated { offset: self.bytes.len() })
    }

    /// A newline-terminated ASCII line (the operands of GLOBAL).
    fn line(&mut self) -> Result<String, PickleError> {
        let rest = &self.bytes[self.pos..];
        let n = rest.iter().position(|&b| b == b'\n').ok_or(PickleError::Truncated { offset: self.bytes.len() })?;
        let line = self.take(n + 1)?;
        String::from_utf8(line[..n].to_vec()).map_err(|_| self.malformed("GLOBAL name is not UTF-8"))
    }

    fn string(&mut self, n: usize) -> Result<(), PickleError> {
        let raw = self.take(n)?;
        let s = std::str::from_utf8(raw).map_err(|_| self.malformed("string is not UTF-8"))?;
        self.push(Value::Str(s.to_owned()));
        Ok(())
    }

    fn bytes_value(&mut self, n: usize) -> Result<(), PickleError> {
        let raw = self.take(n)?.to_vec();
        self.push(Value::Bytes(raw));
        Ok(())
    }

    /// A two's-complement little-endian integer of `n` bytes (LONG1 / LONG4).
    fn long(&mut self, n: usize) -> Result<(), PickleError> {
        let raw = self.take(n)?;
        if n > 8 {
            return Err(self.malformed("integer wider than 64 bits"));
        }
        let negative = raw.last().is_some_and(|&b| b & 0x80 != 0);
        let mut le = [if negative { 0xff } else { 0 }; 8];
        le[..n].copy_from_slice(raw);
        self.push(Value::Int(i64::from_le_bytes(le)));
        Ok(())
    }

    // ---- the stack and the memo ----

    fn malformed(&self, reason: &str) -> PickleError {
        PickleError::Malformed { offset: self.op_start, reason: reason.to_owned() }
    }

    fn push(&mut self, value: Value) {
        self.nodes.push(value);
        self.stack.push(Slot::Node(self.nodes.len() - 1));
    }

    fn push_object(&mut self, class: NodeId, args: NodeId, kwargs: Option<NodeId>) {
        let object = Object { class, args, kwargs, state: None, items: Vec::new(), elements: Vec::new() };
        self.push(Value::Object(object))
    }

    fn peek(&self) -> Result<NodeId, PickleError> {
        match self.stack.last() {
            Some(Slot::Node(id)) => Ok(*id),
            Some(Slot::Mark) => Err(self.malformed("expected a value, found a MARK")),
            None => Err(self.malformed("stack is empty")),
        }
    }

    fn pop(&mut self) -> Result<NodeId, PickleError> {
        let id = self.peek()?;
        self.stack.pop();
        Ok(id)
    }

    fn pop_n(&mut self, n: usize) -> Result<Vec<NodeId>, PickleError> {
        let mut v = (0..n).map(|_| self.pop()).collect::<Result<Vec<_>, _>>()?;
        v.reverse();
        Ok(v)
    }

    fn pop_to_mark(&mut self) -> Result<Vec<NodeId>, PickleError> {
        let mark = self.stack.iter().rposition(|s| matches!(s, Slot::Mark));
        let mark = mark.ok_or_else(|| self.malformed("no MARK on the stack"))?;
        let values = self.stack.split_off(mark + 1);
        self.stack.pop();
        Ok(values.into_iter().filter_map(|s| if let Slot::Node(id) = s { Some(id) } else { None }).collect())
    }

    fn pop_str(&mut self) -> Result<String, PickleError> {
        let id = self.pop()?;
        match &self.nodes[id] {
            Value::Str(s) => Ok(s.clone()),
            _ => Err(self.malformed("STACK_GLOBAL operand is not a string")),
        }
    }

    fn pairs(&self, flat: Vec<NodeId>) -> Result<Vec<(NodeId, NodeId)>, PickleError> {
        if !flat.len().is_multiple_of(2) {
            return Err(self.malformed("odd number of values for dict items"));
        }
        Ok(flat.chunks_exact(2).map(|kv| (kv[0], kv[1])).collect())
    }

    fn memo_put(&mut self, index: u32) -> Result<(), PickleError> {
        let id = self.peek()?;
        self.memo.insert(index, id);
        Ok(())
    }

    fn memo_get(&mut self, index: u32) -> Result<(), PickleError> {
        let id = *self.memo.get(&index).ok_or_else(|| self.malformed(&format!("memo entry {index} is missing")))?;
        self.stack.push(Slot::Node(id));
        Ok(())
    }

    // ---- mutation of the object on top of the stack ----

    fn set_items(&mut self, items: Vec<(NodeId, NodeId)>) -> Result<(), PickleError> {
        let target = self.peek()?;
        match &mut self.nodes[target] {
            Value::Dict(d) => d.extend(items),
            Value::Object(o) => o.items.extend(items),
            _ => return Err(self.malformed("SETITEM on a value that is not a dict")),
        }
        Ok(())
    }

    fn append(&mut self, values: Vec<NodeId>) -> Result<(), PickleError> {
        let target = self.peek()?;
        match &mut self.nodes[target] {
            Value::List(l) => l.extend(values),
            Value::Object(o) => o.elements.extend(values),
            _ => return Err(self.malformed("APPEND on a value that is not a list")),
        }
        Ok(())
    }

    /// BUILD: a dict is updated with a dict state; an object keeps the state as is.
    fn build(&mut self, state: NodeId) -> Result<(), PickleError> {
        let target = self.peek()?;
        let state_items = match &self.nodes[state] {
            Value::Dict(items) => Some(items.clone()),
            _ => None,
        };
        match (&mut self.nodes[target], state_items) {
            (Value::Object(o), _) => o.state = Some(state),
            (Value::Dict(d), Some(items)) => d.extend(items),
            _ => return Err(self.malformed("BUILD on a value that is not an object")),
        }
        Ok(())
    }
}

/// Hand-assembles pickle streams for tests, opcode by opcode.
#[cfg(test)]
pub(crate) mod assemble {
    /// A growing pickle stream; each method appends one opcode with its operands.
    #[derive(Default)]
    pub struct Stream(pub Vec<u8>);

    impl Stream {
        pub fn new() -> Self {
            Stream(vec![0x80, 2])
        }
        pub fn op(&mut self, opcode: u8) -> &mut Self {
            self.0.push(opcode);
            self
        }
        pub fn str(&mut self, s: &str) -> &mut Self {
            self.0.push(b'X');
            self.0.extend((s.len() as u32).to_le_bytes());
            self.0.extend(s.as_bytes());
            self
        }
        pub fn int(&mut self, v: i32) -> &mut Self {
            self.0.push(b'J');
            self.0.extend(v.to_le_bytes());
            self
        }
        pub fn float(&mut self, v: f64) -> &mut Self {
            self.0.push(b'G');
            self.0.extend(v.to_be_bytes());
            self
        }
        pub fn global(&mut self, module: &str, name: &str) -> &mut Self {
            self.0.push(b'c');
            self.0.extend(format!("{module}\n{name}\n").as_bytes());
            self
        }
        pub fn put(&mut self, i: u8) -> &mut Self {
            self.0.extend([b'q', i]);
            self
        }
        pub fn get(&mut self, i: u8) -> &mut Self {
            self.0.extend([b'h', i]);
            self
        }
        /// A tuple of small ints: MARK, BININT..., TUPLE.
        pub fn int_tuple(&mut self, values: &[i32]) -> &mut Self {
            self.op(b'(');
            for &v in values {
                self.int(v);
            }
            self.op(b't')
        }
        pub fn stop(&mut self) -> Vec<u8> {
            self.0.push(b'.');
            self.0.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::assemble::Stream;
    use super::*;

    #[test]
    fn unknown_dict_subclass_keeps_its_items() {
        // An AttributeDict as Lightning pickles it: NEWOBJ on an unknown class, then SETITEMS.
        let bytes = Stream::new()
            .global("lightning.fabric.utilities.data", "AttributeDict")
            .op(b')')
            .op(0x81)
            .op(b'(')
            .str("lr")
            .float(1e-4)
            .str("name")
            .str("rdd")
            .op(b'u')
            .stop();
        let p = Pickle::parse(&bytes).unwrap();
        let (module, name, _) = p.call(p.root()).unwrap();
        assert_eq!((module, name), ("lightning.fabric.utilities.data", "AttributeDict"));
        let lr = p.lookup(p.root(), "lr").unwrap();
        assert_eq!(p.get(lr), &Value::Float(1e-4));
        assert_eq!(p.as_str(p.lookup(p.root(), "name").unwrap()), Some("rdd"));
    }

    #[test]
    fn memo_shares_containers_filled_after_memoization() {
        // d = {}; memo[0] = d; outer = [d, d]; d['k'] = 7 afterwards.
        let mut s = Stream::new();
        s.op(b']').put(1).op(b'}').put(0);
        s.op(b'a').get(0).op(b'a'); // outer.append(d); outer.append(memo[0])
        s.get(0).str("k").int(7).op(b's').op(b'0'); // memo[0]['k'] = 7; pop it
        let bytes = s.stop();
        let p = Pickle::parse(&bytes).unwrap();
        let outer = p.sequence(p.root()).unwrap();
        assert_eq!(outer.len(), 2);
        for &d in outer {
            assert_eq!(p.as_int(p.lookup(d, "k").unwrap()), Some(7));
        }
    }

    #[test]
    fn reduce_keeps_callable_and_args_and_build_keeps_state() {
        let bytes = Stream::new()
            .global("torch.optim.adam", "Adam")
            .int_tuple(&[1, 2])
            .op(b'R')
            .op(b'}')
            .str("betas")
            .int(9)
            .op(b's')
            .op(b'b')
            .stop();
        let p = Pickle::parse(&bytes).unwrap();
        let (_, name, object) = p.call(p.root()).unwrap();
        assert_eq!(name, "Adam");
        let args: Vec<_> = p.sequence(object.args).unwrap().iter().map(|&a| p.as_int(a)).collect();
        assert_eq!(args, vec![Some(1), Some(2)]);
        let state = object.state.unwrap();
        assert_eq!(p.as_int(p.lookup(state, "betas").unwrap()), Some(9));
    }

    #[test]
    fn protocol_4_opcodes_and_negative_longs() {
        let mut s = Stream(vec![0x80, 4, 0x95, 0, 0, 0, 0, 0, 0, 0, 0]);
        s.0.extend([0x8c, 5]);
        s.0.extend(b"torch");
        s.op(0x94);
        s.0.extend([0x8c, 11]);
        s.0.extend(b"FloatStorag");
        s.op(0x93).op(0x94);
        s.0.extend([0x8a, 2, 0x00, 0xff]); // LONG1 -256
        s.op(0x86);
        let bytes = s.stop();
        let p = Pickle::parse(&bytes).unwrap();
        let t = p.sequence(p.root()).unwrap();
        assert_eq!(p.global(t[0]), Some(("torch", "FloatStorag")));
        assert_eq!(p.as_int(t[1]), Some(-256));
    }

    #[test]
    fn bad_streams_are_errors_not_panics() {
        let good = Stream::new().str("abc").int_tuple(&[1, 2, 3]).op(0x86).stop();
        for cut in 0..good.len() {
            assert!(Pickle::parse(&good[..cut]).is_err(), "prefix of {cut} bytes parsed");
        }
        let cases: [&[u8]; 6] = [
            &[0x80, 2, b'.'],                         // STOP on an empty stack
            &[0x80, 2, b't', b'.'],                   // TUPLE without MARK
            &[0x80, 2, b'h', 3, b'.'],                // missing memo entry
            &[0x80, 2, b'N', b'N', b's', b'.'],       // SETITEM on None
            &[0x80, 2, b'X', 0xff, 0xff, 0xff, 0xff], // string longer than the stream
            &[0x80, 2, b'I', b'1', b'\n', b'.'],      // protocol-0 INT: not supported
        ];
        for bytes in cases {
            assert!(Pickle::parse(bytes).is_err(), "{bytes:?} parsed");
        }
    }
}
