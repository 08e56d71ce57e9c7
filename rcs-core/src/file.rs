//! Hierarchy files in RON: a located parse into a [`HierarchyConfig`].
//!
//! The file is read by a small RON parser that keeps the line and column of every
//! value, so each mistake is reported where it is. A node's `params` are handed to its
//! kind as RON text (deserialized there with `ron` and serde), with their location, so
//! errors inside them are located too.
//!
//! ```ron
//! Hierarchy(
//!     name: "demo",
//!     seed: 7,
//!     fault_policy: RestartNode,            // HaltLevel | RestartNode | SafeStop
//!     levels: [
//!         // spin_us: auto sizes the spin from measured wake-up latency at each real-time start
//!         (level: Servo, period_ms: 1.0, overrun: Skip, spin_us: 100, rt_priority: 80, cpu: 1),
//!         (level: Prim, rate_hz: 20),       // or period_ns; none: the default period
//!     ],
//!     // record_every: N / record_max_hz: F thin an entry's channel in recordings
//!     entries: [(name: "count", history: 8, record_every: 10), (name: "ext", external: true)],
//!     nodes: [
//!         (name: "ticks", kind: "counter", level: Servo, params: (step: 2), wires: {"out": "count"}),
//!         (name: "copy", kind: "relay_u64", level: Prim, every: 2, wires: {"in": "count", "out": "copy"}),
//!     ],
//!     links: [(from: "planner.out", to: "axis")],   // superior.port -> subordinate
//!     lock_memory: true,                    // mlockall in real time (tried, reported)
//!     cycle_phase: avoid_tick,              // deadlines clear of the kernel tick | free | 250 (us)
//! )
//! ```

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use crate::config::{
    CyclePhase, EntryConfig, FaultPolicy, HierarchyConfig, LevelConfig, LinkConfig, NodeConfig,
    NodeSource, OverrunPolicy, PeriodSpec, RecordRate, ThreadOptions,
};
use crate::error::{ConfigError, ConfigErrors, Error, Loc};
use crate::hierarchy::Hierarchy;
use crate::node::Role;
use crate::registry::{Params, Registry};
use crate::time::Level;

#[derive(Clone, Debug)]
enum V {
    Str(String),
    Num {
        f: f64,
        int: Option<i128>,
    },
    Bool(bool),
    Ident(String),
    /// `Name(...)` or `(...)` with fields.
    Struct(Option<String>, Vec<(String, usize, Val)>),
    /// `Name(...)` or `(...)` with positional items.
    Tuple(Option<String>, Vec<Val>),
    List(Vec<Val>),
    Map(Vec<(Val, Val)>),
}

#[derive(Clone, Debug)]
struct Val {
    v: V,
    start: usize,
    end: usize,
}

struct Parser<'a> {
    src: &'a str,
    b: &'a [u8],
    pos: usize,
    depth: usize,
}

type PResult<T> = Result<T, (usize, String)>;

impl<'a> Parser<'a> {
    fn skip_ws(&mut self) -> PResult<()> {
        loop {
            while self.pos < self.b.len() && (self.b[self.pos] as char).is_ascii_whitespace() {
                self.pos += 1;
            }
            if self.b[self.pos..].starts_with(b"//") {
                while self.pos < self.b.len() && self.b[self.pos] != b'\n' {
                    self.pos += 1;
                }
            } else if self.b[self.pos..].starts_with(b"/*") {
                let start = self.pos;
                match self.src[self.pos + 2..].find("*/") {
                    Some(i) => self.pos += i + 4,
                    None => return Err((start, "unterminated block comment".into())),
                }
            } else {
                return Ok(());
            }
        }
    }

    fn peek(&mut self) -> PResult<Option<u8>> {
        self.skip_ws()?;
        Ok(self.b.get(self.pos).copied())
    }

    fn expect(&mut self, c: u8, what: &str) -> PResult<()> {
        match self.peek()? {
            Some(x) if x == c => {
                self.pos += 1;
                Ok(())
            }
            Some(_) => Err((self.pos, format!("expected {what}, found {}", self.found()))),
            None => Err((self.pos, format!("expected {what}, found end of file"))),
        }
    }

    fn found(&self) -> String {
        match self.src[self.pos..].chars().next() {
            Some(c) => format!("`{c}`"),
            None => "end of file".into(),
        }
    }

    fn ident(&mut self) -> Option<String> {
        let start = self.pos;
        let mut end = start;
        while end < self.b.len() && (self.b[end].is_ascii_alphanumeric() || self.b[end] == b'_') {
            end += 1;
        }
        if end == start || self.b[start].is_ascii_digit() {
            return None;
        }
        self.pos = end;
        Some(self.src[start..end].to_string())
    }

    fn value(&mut self) -> PResult<Val> {
        self.depth += 1;
        if self.depth > 64 {
            return Err((self.pos, "nesting too deep (more than 64 levels)".into()));
        }
        let c = self.peek()?;
        let start = self.pos;
        let v = match c {
            None => return Err((self.pos, "expected a value, found end of file".into())),
            Some(b'"') => V::Str(self.string()?),
            Some(b'r') if matches!(self.b.get(self.pos + 1), Some(b'"' | b'#')) => {
                V::Str(self.raw_string()?)
            }
            Some(b'[') => {
                self.pos += 1;
                V::List(self.delimited(b']', " in list", Self::value)?)
            }
            Some(b'{') => {
                self.pos += 1;
                V::Map(self.delimited(b'}', " in map", |p| {
                    let k = p.value()?;
                    p.expect(b':', "`:` after map key")?;
                    Ok((k, p.value()?))
                })?)
            }
            Some(b'(') => self.paren(None)?,
            Some(c) if c == b'-' || c == b'+' || c == b'.' || c.is_ascii_digit() => {
                self.number()?
            }
            Some(c) if c.is_ascii_alphabetic() || c == b'_' => {
                let id = self.ident().unwrap_or_default();
                match id.as_str() {
                    "true" => V::Bool(true),
                    "false" => V::Bool(false),
                    "inf" => V::Num {
                        f: f64::INFINITY,
                        int: None,
                    },
                    "NaN" => V::Num {
                        f: f64::NAN,
                        int: None,
                    },
                    _ => {
                        if self.b.get(self.pos) == Some(&b'(') {
                            self.paren(Some(id))?
                        } else {
                            V::Ident(id)
                        }
                    }
                }
            }
            Some(_) => {
                return Err((
                    self.pos,
                    format!("expected a value, found {}", self.found()),
                ));
            }
        };
        self.depth -= 1;
        Ok(Val {
            v,
            start,
            end: self.pos,
        })
    }

    fn paren(&mut self, name: Option<String>) -> PResult<V> {
        self.expect(b'(', "`(`")?;
        // fields if `ident :` follows
        let save = self.pos;
        self.skip_ws()?;
        let is_struct = match self.ident() {
            Some(_) => self.peek()? == Some(b':'),
            None => false,
        };
        self.pos = save;
        if self.peek()? == Some(b')') {
            self.pos += 1;
            return Ok(V::Struct(name, Vec::new()));
        }
        if is_struct {
            let fields = self.delimited(b')', " after field", |p| {
                let at = p.pos;
                let Some(id) = p.ident() else {
                    return Err((p.pos, format!("expected a field name, found {}", p.found())));
                };
                p.expect(b':', "`:` after field name")?;
                Ok((id, at, p.value()?))
            })?;
            Ok(V::Struct(name, fields))
        } else {
            Ok(V::Tuple(name, self.delimited(b')', "", Self::value)?))
        }
    }

    /// Parses `item, item, ... close` (the opening delimiter already consumed; a trailing
    /// comma allowed), one `item` call per element. `what` finishes the error message
    /// "expected `,` or `close`...".
    fn delimited<T>(
        &mut self,
        close: u8,
        what: &str,
        mut item: impl FnMut(&mut Self) -> PResult<T>,
    ) -> PResult<Vec<T>> {
        let mut items = Vec::new();
        loop {
            if self.peek()? == Some(close) {
                self.pos += 1;
                return Ok(items);
            }
            items.push(item(self)?);
            match self.peek()? {
                Some(b',') => self.pos += 1,
                Some(c) if c == close => {}
                _ => {
                    return Err((
                        self.pos,
                        format!(
                            "expected `,` or `{}`{what}, found {}",
                            close as char,
                            self.found()
                        ),
                    ));
                }
            }
        }
    }

    fn string(&mut self) -> PResult<String> {
        let start = self.pos;
        self.pos += 1;
        let mut out = String::new();
        let mut chars = self.src[self.pos..].char_indices();
        while let Some((i, c)) = chars.next() {
            match c {
                '"' => {
                    self.pos += i + 1;
                    return Ok(out);
                }
                '\\' => match chars.next() {
                    Some((_, 'n')) => out.push('\n'),
                    Some((_, 't')) => out.push('\t'),
                    Some((_, 'r')) => out.push('\r'),
                    Some((_, '0')) => out.push('\0'),
                    Some((_, c @ ('\\' | '"' | '\''))) => out.push(c),
                    Some((j, c)) => {
                        return Err((self.pos + j, format!("unknown escape `\\{c}` in string")));
                    }
                    None => break,
                },
                c => out.push(c),
            }
        }
        Err((start, "unterminated string".into()))
    }

    fn raw_string(&mut self) -> PResult<String> {
        let start = self.pos;
        self.pos += 1;
        let mut hashes = 0;
        while self.b.get(self.pos) == Some(&b'#') {
            hashes += 1;
            self.pos += 1;
        }
        if self.b.get(self.pos) != Some(&b'"') {
            return Err((self.pos, "expected `\"` in raw string".into()));
        }
        self.pos += 1;
        let close = format!("\"{}", "#".repeat(hashes));
        match self.src[self.pos..].find(&close) {
            Some(i) => {
                let s = self.src[self.pos..self.pos + i].to_string();
                self.pos += i + close.len();
                Ok(s)
            }
            None => Err((start, "unterminated raw string".into())),
        }
    }

    fn number(&mut self) -> PResult<V> {
        let start = self.pos;
        let mut end = start;
        while end < self.b.len()
            && (self.b[end].is_ascii_alphanumeric()
                || matches!(self.b[end], b'.' | b'_' | b'-' | b'+'))
        {
            // a sign is part of the number only at the start or after an exponent
            if matches!(self.b[end], b'-' | b'+')
                && end != start
                && !matches!(self.b[end - 1], b'e' | b'E')
            {
                break;
            }
            end += 1;
        }
        let text: String = self.src[start..end].chars().filter(|&c| c != '_').collect();
        self.pos = end;
        if let Ok(i) = text.parse::<i128>() {
            return Ok(V::Num {
                f: i as f64,
                int: Some(i),
            });
        }
        if let Some(hex) = text.strip_prefix("0x")
            && let Ok(i) = i128::from_str_radix(hex, 16)
        {
            return Ok(V::Num {
                f: i as f64,
                int: Some(i),
            });
        }
        match text.parse::<f64>() {
            Ok(f) if !text.ends_with('.') || text.len() > 1 => Ok(V::Num { f, int: None }),
            _ => Err((
                start,
                format!("`{}` is not a number", &self.src[start..end]),
            )),
        }
    }
}

struct Lines {
    starts: Vec<usize>,
}

impl Lines {
    fn new(src: &str) -> Self {
        let mut starts = vec![0];
        starts.extend(src.match_indices('\n').map(|(i, _)| i + 1));
        Lines { starts }
    }
    fn loc(&self, src: &str, pos: usize) -> Loc {
        let pos = pos.min(src.len());
        let line = self.starts.partition_point(|&s| s <= pos).max(1);
        let ls = self.starts[line - 1];
        let col = src.get(ls..pos).map_or(1, |s| s.chars().count() + 1);
        Loc {
            line: line as u32,
            col: col as u32,
        }
    }
}

struct Conv<'a> {
    src: &'a str,
    lines: Lines,
    file: Option<Arc<str>>,
    errs: Vec<ConfigError>,
}

fn kind_name(v: &V) -> String {
    match v {
        V::Str(_) => "a string".into(),
        V::Num { int: Some(_), .. } => "an integer".into(),
        V::Num { .. } => "a number".into(),
        V::Bool(_) => "a boolean".into(),
        V::Ident(i) => format!("`{i}`"),
        V::Struct(..) => "a struct".into(),
        V::Tuple(Some(n), items) => format!("`{n}(...)` with {} item(s)", items.len()),
        V::Tuple(None, items) => format!("a tuple of {} item(s)", items.len()),
        V::List(_) => "a list".into(),
        V::Map(_) => "a map".into(),
    }
}

impl Conv<'_> {
    fn loc(&self, pos: usize) -> Loc {
        self.lines.loc(self.src, pos)
    }
    fn err(&mut self, pos: usize, code: &'static str, message: String) {
        let loc = self.loc(pos);
        self.errs.push(ConfigError {
            file: self.file.clone(),
            loc: Some(loc),
            code,
            message,
        });
    }
    fn wrong(&mut self, v: &Val, field: &str, expected: &str) {
        self.err(
            v.start,
            "wrong-type",
            format!("`{field}`: expected {expected}, found {}", kind_name(&v.v)),
        );
    }
    fn string(&mut self, v: &Val, field: &str) -> Option<String> {
        match &v.v {
            V::Str(s) => Some(s.clone()),
            _ => {
                self.wrong(v, field, "a string in double quotes");
                None
            }
        }
    }
    fn uint(&mut self, v: &Val, field: &str) -> Option<u64> {
        match &v.v {
            V::Num { int: Some(i), .. } if *i >= 0 && *i <= i128::from(u64::MAX) => Some(*i as u64),
            V::Num { int: Some(_), .. } => {
                self.err(
                    v.start,
                    "wrong-type",
                    format!("`{field}`: expected a whole number >= 0"),
                );
                None
            }
            _ => {
                self.wrong(v, field, "a whole number");
                None
            }
        }
    }
    fn float(&mut self, v: &Val, field: &str) -> Option<f64> {
        match &v.v {
            V::Num { f, .. } => Some(*f),
            _ => {
                self.wrong(v, field, "a number");
                None
            }
        }
    }
    fn boolean(&mut self, v: &Val, field: &str) -> Option<bool> {
        match &v.v {
            V::Bool(b) => Some(*b),
            _ => {
                self.wrong(v, field, "`true` or `false`");
                None
            }
        }
    }
    fn ident<T>(
        &mut self,
        v: &Val,
        field: &str,
        options: &[&str],
        parse: impl Fn(&str) -> Option<T>,
    ) -> Option<T> {
        match &v.v {
            V::Ident(s) => match parse(s) {
                Some(t) => Some(t),
                None => {
                    self.err(
                        v.start,
                        "unknown-variant",
                        format!(
                            "`{field}`: unknown value `{s}`; expected one of: {}",
                            options.join(", ")
                        ),
                    );
                    None
                }
            },
            _ => {
                self.wrong(v, field, &format!("one of: {}", options.join(", ")));
                None
            }
        }
    }
    fn fields<'v>(
        &mut self,
        v: &'v Val,
        what: &str,
        names: &[&str],
        allowed_struct_names: &[&str],
    ) -> Option<Vec<(&'v str, usize, &'v Val)>> {
        let V::Struct(name, fields) = &v.v else {
            self.wrong(v, what, "a struct `( field: value, ... )`");
            return None;
        };
        if let Some(n) = name
            && !allowed_struct_names.contains(&n.as_str())
        {
            self.err(
                v.start,
                "wrong-type",
                format!("expected {what}, found struct `{n}`"),
            );
        }
        let mut out: Vec<(&str, usize, &Val)> = Vec::new();
        for (k, at, fv) in fields {
            if !names.contains(&k.as_str()) {
                self.err(
                    *at,
                    "unknown-field",
                    format!(
                        "unknown field `{k}` in {what}; expected one of: {}",
                        names.join(", ")
                    ),
                );
                continue;
            }
            if out.iter().any(|(n, _, _)| n == k) {
                self.err(
                    *at,
                    "duplicate-field",
                    format!("field `{k}` appears twice in {what}"),
                );
                continue;
            }
            out.push((k.as_str(), *at, fv));
        }
        Some(out)
    }
    fn list<'v>(&mut self, v: &'v Val, field: &str) -> &'v [Val] {
        match &v.v {
            V::List(items) => items,
            _ => {
                self.wrong(v, field, "a list `[ ... ]`");
                &[]
            }
        }
    }
}

const LEVELS: [&str; 6] = ["Servo", "Prim", "EMove", "Task", "Group", "Tribe"];
const POLICIES: [&str; 3] = ["HaltLevel", "RestartNode", "SafeStop"];
const OVERRUNS: [&str; 3] = ["Skip", "CatchUp", "Fault"];
const ROLES: [&str; 3] = ["SP", "WM", "BG"];

fn policy(s: &str) -> Option<FaultPolicy> {
    match s {
        "HaltLevel" => Some(FaultPolicy::HaltLevel),
        "RestartNode" => Some(FaultPolicy::RestartNode),
        "SafeStop" => Some(FaultPolicy::SafeStop),
        _ => None,
    }
}

fn overrun(s: &str) -> Option<OverrunPolicy> {
    match s {
        "Skip" => Some(OverrunPolicy::Skip),
        "CatchUp" => Some(OverrunPolicy::CatchUp),
        "Fault" => Some(OverrunPolicy::Fault),
        _ => None,
    }
}

/// Parses a hierarchy file's text into a raw configuration. `file` names it in errors.
///
/// # Errors
/// Syntax errors (the first one, located) or every structural error found (unknown or
/// duplicate fields, wrong value types, unknown levels or policies, missing fields).
pub fn parse_config(text: &str, file: Option<&str>) -> Result<HierarchyConfig, ConfigErrors> {
    let file: Option<Arc<str>> = file.map(Into::into);
    let mut p = Parser {
        src: text,
        b: text.as_bytes(),
        pos: 0,
        depth: 0,
    };
    let lines = Lines::new(text);
    let syntax = |pos: usize, msg: String| {
        ConfigErrors(vec![ConfigError {
            file: file.clone(),
            loc: Some(lines.loc(text, pos)),
            code: "syntax",
            message: msg,
        }])
    };
    let root = match p.value() {
        Ok(v) => v,
        Err((pos, msg)) => return Err(syntax(pos, msg)),
    };
    match p.peek() {
        Ok(None) => {}
        Ok(Some(_)) => {
            return Err(syntax(
                p.pos,
                format!("unexpected {} after the hierarchy", p.found()),
            ));
        }
        Err((pos, msg)) => return Err(syntax(pos, msg)),
    }
    let mut c = Conv {
        src: text,
        lines,
        file: file.clone(),
        errs: Vec::new(),
    };
    let mut cfg = HierarchyConfig::new("hierarchy");
    cfg.file = file;
    cfg.text = Some(text.into());
    let top = [
        "name",
        "seed",
        "fault_policy",
        "levels",
        "entries",
        "nodes",
        "links",
        "event_capacity",
        "lock_memory",
        "cycle_phase",
    ];
    let Some(fields) = c.fields(&root, "the hierarchy", &top, &["Hierarchy"]) else {
        return Err(ConfigErrors(c.errs));
    };
    for (k, _, v) in fields {
        match k {
            "name" => {
                if let Some(s) = c.string(v, k) {
                    cfg.name = s;
                }
            }
            "seed" => cfg.seed = c.uint(v, k).unwrap_or(0),
            "event_capacity" => cfg.event_capacity = c.uint(v, k).unwrap_or(256) as usize,
            "lock_memory" => cfg.lock_memory = c.boolean(v, k).unwrap_or(false),
            "cycle_phase" => match &v.v {
                V::Num { f: us, .. } if us.is_finite() && (0.0..1000.0).contains(us) => {
                    cfg.cycle_phase = CyclePhase::Offset(Duration::from_nanos((us * 1e3) as u64));
                }
                V::Num { f: us, .. } => c.err(
                    v.start,
                    "bad-phase",
                    format!(
                        "`cycle_phase`: {us} is not a number of microseconds from 0 to below 1000 (or `avoid_tick`, `free`)"
                    ),
                ),
                _ => {
                    if let Some(p) = c.ident(v, k, &["avoid_tick", "free", "microseconds below 1000"], |s| match s {
                        "avoid_tick" => Some(CyclePhase::AvoidTick),
                        "free" => Some(CyclePhase::Free),
                        _ => None,
                    }) {
                        cfg.cycle_phase = p;
                    }
                }
            },
            "fault_policy" => {
                if let Some(p) = c.ident(v, k, &POLICIES, policy) {
                    cfg.fault_policy = p;
                }
            }
            "levels" => {
                for item in c.list(v, k) {
                    if let Some(l) = level(&mut c, item) {
                        cfg.levels.push(l);
                    }
                }
            }
            "entries" => {
                for item in c.list(v, k) {
                    if let Some(e) = entry(&mut c, item) {
                        cfg.entries.push(e);
                    }
                }
            }
            "nodes" => {
                if !matches!(v.v, V::List(_)) {
                    cfg.incomplete = true;
                }
                for item in c.list(v, k) {
                    match node(&mut c, item) {
                        Ok(n) => cfg.nodes.push(n),
                        Err(Some(name)) => {
                            cfg.ignored_nodes.push(name);
                            cfg.incomplete = true;
                        }
                        Err(None) => cfg.incomplete = true,
                    }
                }
            }
            "links" => {
                for item in c.list(v, k) {
                    if let Some(l) = link(&mut c, item) {
                        cfg.links.push(l);
                    }
                }
            }
            _ => {}
        }
    }
    cfg.parse_errors = c.errs;
    Ok(cfg)
}

fn level(c: &mut Conv<'_>, v: &Val) -> Option<LevelConfig> {
    let names = [
        "level",
        "period_ms",
        "rate_hz",
        "period_ns",
        "overrun",
        "spin_us",
        "rt_priority",
        "cpu",
    ];
    let fields = c.fields(v, "a level", &names, &[])?;
    let mut level = None;
    let mut periods = Vec::new();
    let mut out = LevelConfig {
        level: Level::Servo,
        period: PeriodSpec::Default,
        overrun: OverrunPolicy::Skip,
        spin: None,
        thread: ThreadOptions::default(),
        loc: Some(c.loc(v.start)),
    };
    let mut ok = true;
    for (k, at, fv) in fields {
        match k {
            "level" => level = c.ident(fv, k, &LEVELS, Level::from_name),
            "period_ms" => match c.float(fv, k) {
                Some(f) => periods.push((at, PeriodSpec::Millis(f))),
                None => ok = false,
            },
            "rate_hz" => match c.float(fv, k) {
                Some(f) => periods.push((at, PeriodSpec::Hz(f))),
                None => ok = false,
            },
            "period_ns" => match c.uint(fv, k) {
                Some(n) => periods.push((at, PeriodSpec::Nanos(n))),
                None => ok = false,
            },
            "overrun" => match c.ident(fv, k, &OVERRUNS, overrun) {
                Some(o) => out.overrun = o,
                None => ok = false,
            },
            "rt_priority" => match c.uint(fv, k) {
                Some(p) => out.thread.rt_priority = Some(p.min(255) as u8),
                None => ok = false,
            },
            "cpu" => match c.uint(fv, k) {
                Some(n) => out.thread.cpu = Some(n as usize),
                None => ok = false,
            },
            "spin_us" => match &fv.v {
                V::Ident(a) if a == "auto" => out.thread.auto_spin = true,
                V::Num { f: us, .. } if us.is_finite() && (0.0..=1e6).contains(us) => {
                    out.spin = Some(Duration::from_nanos((us * 1e3) as u64));
                }
                V::Num { f: us, .. } => {
                    c.err(
                        fv.start,
                        "bad-spin",
                        format!("`spin_us`: {us} is not between 0 and 1000000 (or `auto`)"),
                    );
                    ok = false;
                }
                _ => {
                    c.wrong(fv, k, "a number of microseconds or `auto`");
                    ok = false;
                }
            },
            _ => {}
        }
    }
    if periods.len() > 1 {
        c.err(
            periods[1].0,
            "conflicting-period",
            "a level takes one of `period_ms`, `rate_hz`, `period_ns`, not several".into(),
        );
        ok = false;
    }
    if let Some((_, p)) = periods.first() {
        out.period = *p;
    }
    match level {
        Some(l) => out.level = l,
        None => {
            if !c.errs.iter().any(|e| e.loc == Some(c.loc(v.start))) {
                c.err(
                    v.start,
                    "missing-field",
                    "a level needs `level: Servo | Prim | EMove | Task | Group | Tribe`".into(),
                );
            }
            return None;
        }
    }
    // a level with a bad option is still declared (its error is reported already), so
    // its nodes do not cascade into `undeclared-level` errors
    let _ = ok;
    Some(out)
}

fn entry(c: &mut Conv<'_>, v: &Val) -> Option<EntryConfig> {
    let fields = c.fields(
        v,
        "an entry",
        &[
            "name",
            "history",
            "external",
            "record_every",
            "record_max_hz",
        ],
        &[],
    )?;
    let mut e = EntryConfig {
        loc: Some(c.loc(v.start)),
        ..EntryConfig::default()
    };
    let mut named = false;
    for (k, _, fv) in fields {
        match k {
            "name" => {
                if let Some(s) = c.string(fv, k) {
                    e.name = s;
                    named = true;
                }
            }
            "history" => e.history = c.uint(fv, k).unwrap_or(0).min(1 << 20) as usize,
            "external" => e.external = c.boolean(fv, k).unwrap_or(false),
            "record_every" | "record_max_hz" => {
                if e.record.is_some() {
                    c.err(
                        fv.start,
                        "bad-record-rate",
                        format!("`{k}`: an entry takes one record rate; set `record_every` or `record_max_hz`, not both"),
                    );
                } else if k == "record_every" {
                    e.record = c
                        .uint(fv, k)
                        .map(|n| RecordRate::EveryNth(u32::try_from(n).unwrap_or(u32::MAX)));
                } else {
                    e.record = c.float(fv, k).map(RecordRate::MaxHz);
                }
            }
            _ => {}
        }
    }
    if !named {
        c.err(
            v.start,
            "missing-field",
            "an entry needs `name: \"...\"`".into(),
        );
        return None;
    }
    Some(e)
}

fn node(c: &mut Conv<'_>, v: &Val) -> Result<NodeConfig, Option<String>> {
    let names = [
        "name",
        "kind",
        "level",
        "role",
        "every",
        "params",
        "wires",
        "fault_policy",
    ];
    let Some(fields) = c.fields(v, "a node", &names, &[]) else {
        return Err(None);
    };
    let mut name = None;
    let mut kind = None;
    let mut level = None;
    let mut n = NodeConfig::kind("", "", Level::Servo);
    n.loc = Some(c.loc(v.start));
    let mut broken = false;
    let mut params = Params::none();
    for (k, _, fv) in fields {
        match k {
            "name" => name = c.string(fv, k),
            "kind" => {
                n.kind_loc = Some(c.loc(fv.start));
                kind = c.string(fv, k);
            }
            "level" => {
                n.level_loc = Some(c.loc(fv.start));
                level = c.ident(fv, k, &LEVELS, Level::from_name);
            }
            "role" => {
                n.role_loc = Some(c.loc(fv.start));
                n.role = c.ident(fv, k, &ROLES, Role::from_name);
                broken |= n.role.is_none();
            }
            "every" => {
                n.every_loc = Some(c.loc(fv.start));
                match c.uint(fv, k) {
                    Some(e) => n.every = e,
                    None => broken = true,
                }
            }
            "params" => {
                n.params_loc = Some(c.loc(fv.start));
                params = Params::located(c.src[fv.start..fv.end].to_string(), c.loc(fv.start));
            }
            "wires" => match &fv.v {
                V::Map(items) => {
                    for (pk, pv) in items {
                        let (Some(port), Some(target)) =
                            (c.string(pk, "wires key"), c.string(pv, "wires value"))
                        else {
                            broken = true;
                            continue;
                        };
                        n.wires.push((port, target, Some(c.loc(pk.start))));
                    }
                }
                _ => {
                    c.wrong(fv, k, "a map `{\"port\": \"entry\", ...}`");
                    broken = true;
                }
            },
            "fault_policy" => {
                n.fault_policy = c.ident(fv, k, &POLICIES, policy);
                broken |= n.fault_policy.is_none();
            }
            _ => {}
        }
    }
    let missing: Vec<&str> = [
        ("name", name.is_none()),
        ("kind", kind.is_none()),
        ("level", level.is_none()),
    ]
    .into_iter()
    .filter(|(_, m)| *m)
    .map(|(f, _)| f)
    .collect();
    let reported_here = |c: &Conv<'_>, f: &str| {
        c.errs
            .iter()
            .any(|e| e.message.starts_with(&format!("`{f}`")))
    };
    let unreported: Vec<&str> = missing
        .iter()
        .copied()
        .filter(|f| !reported_here(c, f))
        .collect();
    if !unreported.is_empty() {
        c.err(
            v.start,
            "missing-field",
            format!(
                "node is missing {}; a node needs `name`, `kind` and `level`",
                unreported
                    .iter()
                    .map(|f| format!("`{f}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        );
    }
    let (Some(name), Some(kind), Some(level)) = (name.clone(), kind, level) else {
        return Err(name);
    };
    if broken {
        return Err(Some(name));
    }
    n.name = name;
    n.level = level;
    n.source = NodeSource::Kind { kind, params };
    Ok(n)
}

fn link(c: &mut Conv<'_>, v: &Val) -> Option<LinkConfig> {
    let fields = c.fields(v, "a link", &["from", "to"], &[])?;
    let (mut from, mut to) = (None, None);
    for (k, _, fv) in fields {
        match k {
            "from" => from = c.string(fv, k),
            "to" => to = c.string(fv, k),
            _ => {}
        }
    }
    let (Some(from), Some(to)) = (from, to) else {
        c.err(
            v.start,
            "missing-field",
            "a link needs `from: \"superior.port\"` and `to: \"subordinate\"`".into(),
        );
        return None;
    };
    let (superior, port) = match from.split_once('.') {
        Some((s, p)) => (s.to_string(), Some(p.to_string())),
        None => (from, None),
    };
    Some(LinkConfig {
        superior,
        port,
        subordinate: to,
        loc: Some(c.loc(v.start)),
    })
}

/// Parses and builds a hierarchy from text, reporting parse and validation errors
/// together, sorted by position.
///
/// # Errors
/// Every problem found (see [`build`](crate::config::build)).
pub fn load_str(
    text: &str,
    file: Option<&str>,
    registry: &Registry,
) -> Result<Hierarchy, ConfigErrors> {
    let cfg = parse_config(text, file)?;
    cfg.build(registry)
}

/// Reads, parses and builds the hierarchy file at `path`.
///
/// # Errors
/// [`Error::Io`] when the file cannot be read; [`Error::Config`] with every problem.
pub fn load_file(path: impl AsRef<Path>, registry: &Registry) -> Result<Hierarchy, Error> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(load_str(
        &text,
        Some(&path.display().to_string()),
        registry,
    )?)
}
