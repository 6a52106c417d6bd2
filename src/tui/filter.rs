//! The History tab's filter language: `ape<0.02 and local_ba=dl`, `or`, `not`, parentheses,
//! `field in (a, b)`, comparisons `< <= > >= = !=` on numeric fields (ape, rpe, tracking,
//! tracking_median, keyframes, map_points, loops, frames, id, date) and text fields (dataset,
//! sensor, status, tag and the six task keys pose/local_ba/global_ba/sim3/essential_graph/
//! rotation_graph), and bare words or `"quoted text"`, which match tags, notes and the dataset
//! as free text. Adjacent terms without an operator are joined by `and`.
//!
//! Precedence, lowest first: `or`, `and`, `not`. Keywords are case-insensitive. Text matches
//! are case-insensitive; a comparison on a value the run does not have (no APE yet) is false.
//! Errors carry the 1-based character column where they were found.

use std::fmt;

/// A numeric field of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NumericField {
    /// APE rmse (m).
    Ape,
    /// RPE rmse.
    Rpe,
    /// Mean tracking time (ms).
    Tracking,
    /// Median tracking time (ms).
    TrackingMedian,
    /// Keyframes in the final map.
    Keyframes,
    /// Map points in the final map.
    MapPoints,
    /// Loops closed.
    Loops,
    /// Frames processed.
    Frames,
    /// Run id.
    Id,
    /// Creation time (Unix s); literals may be `YYYY-MM-DD`.
    Date,
}

/// A text field of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TextField {
    /// Dataset (folder name or path).
    Dataset,
    /// Sensor (`mono`, `rgbd`, `stereo`).
    Sensor,
    /// Status (`done`, `failed`, ...).
    Status,
    /// Any of the run's tags.
    Tag,
    /// The method of one task, by its index in [`crate::problems::TaskKind::ALL`].
    Task(usize),
}

/// A field named in a comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Field {
    /// Compared as numbers.
    Numeric(NumericField),
    /// Compared as text.
    Text(TextField),
}

/// Every field name the language knows, with its field.
pub const FIELD_NAMES: &[(&str, Field)] = &[
    ("ape", Field::Numeric(NumericField::Ape)),
    ("rpe", Field::Numeric(NumericField::Rpe)),
    ("tracking", Field::Numeric(NumericField::Tracking)),
    (
        "tracking_median",
        Field::Numeric(NumericField::TrackingMedian),
    ),
    ("keyframes", Field::Numeric(NumericField::Keyframes)),
    ("map_points", Field::Numeric(NumericField::MapPoints)),
    ("loops", Field::Numeric(NumericField::Loops)),
    ("frames", Field::Numeric(NumericField::Frames)),
    ("id", Field::Numeric(NumericField::Id)),
    ("date", Field::Numeric(NumericField::Date)),
    ("dataset", Field::Text(TextField::Dataset)),
    ("sensor", Field::Text(TextField::Sensor)),
    ("status", Field::Text(TextField::Status)),
    ("tag", Field::Text(TextField::Tag)),
    ("pose", Field::Text(TextField::Task(0))),
    ("local_ba", Field::Text(TextField::Task(1))),
    ("global_ba", Field::Text(TextField::Task(2))),
    ("sim3", Field::Text(TextField::Task(3))),
    ("essential_graph", Field::Text(TextField::Task(4))),
    ("rotation_graph", Field::Text(TextField::Task(5))),
];

/// A comparison operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CompareOp {
    /// `<`
    Less,
    /// `<=`
    LessEqual,
    /// `>`
    Greater,
    /// `>=`
    GreaterEqual,
    /// `=` (also `==`)
    Equal,
    /// `!=`
    NotEqual,
}

impl CompareOp {
    fn holds(self, ordering: std::cmp::Ordering) -> bool {
        use std::cmp::Ordering::*;
        match self {
            CompareOp::Less => ordering == Less,
            CompareOp::LessEqual => ordering != Greater,
            CompareOp::Greater => ordering == Greater,
            CompareOp::GreaterEqual => ordering != Less,
            CompareOp::Equal => ordering == Equal,
            CompareOp::NotEqual => ordering != Equal,
        }
    }
}

/// A literal of a comparison.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// A number (dates already converted to Unix seconds).
    Number(f64),
    /// Text, lower-cased.
    Text(String),
}

/// A parsed filter expression.
#[derive(Clone, Debug, PartialEq)]
pub enum Expr {
    /// Both hold.
    And(Box<Expr>, Box<Expr>),
    /// Either holds.
    Or(Box<Expr>, Box<Expr>),
    /// Does not hold.
    Not(Box<Expr>),
    /// `field op value`.
    Compare(Field, CompareOp, Value),
    /// `field in (values)`: equal to one of them.
    In(Field, Vec<Value>),
    /// A bare word or quoted text (lower-cased), searched in tags, notes and dataset.
    FreeText(String),
}

/// A parse error with the 1-based character column where it was found.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("column {column}: {message}")]
pub struct FilterError {
    /// 1-based character column.
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

/// What a filter is evaluated against: one run's values.
pub trait FilterSubject {
    /// The value of a numeric field, `None` when the run has none.
    fn number(&self, field: NumericField) -> Option<f64>;
    /// The values of a text field, lower-cased (several for tags; a task method has
    /// alternative spellings such as `lm`, `lmc`, `levenberg-marquardt`).
    fn texts(&self, field: TextField) -> Vec<String>;
    /// Whether the lower-cased `needle` occurs in the run's tags, notes or dataset.
    fn contains_text(&self, needle: &str) -> bool;
}

#[derive(Clone, Debug, PartialEq)]
enum TokenKind {
    Word(String),
    Quoted(String),
    Op(CompareOp),
    LeftParen,
    RightParen,
    Comma,
}

#[derive(Clone, Debug, PartialEq)]
struct Token {
    kind: TokenKind,
    /// 1-based character column of the token's first character.
    column: usize,
}

impl fmt::Display for TokenKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TokenKind::Word(word) => write!(f, "`{word}`"),
            TokenKind::Quoted(text) => write!(f, "\"{text}\""),
            TokenKind::Op(op) => write!(f, "`{}`", op_text(*op)),
            TokenKind::LeftParen => write!(f, "`(`"),
            TokenKind::RightParen => write!(f, "`)`"),
            TokenKind::Comma => write!(f, "`,`"),
        }
    }
}

fn op_text(op: CompareOp) -> &'static str {
    match op {
        CompareOp::Less => "<",
        CompareOp::LessEqual => "<=",
        CompareOp::Greater => ">",
        CompareOp::GreaterEqual => ">=",
        CompareOp::Equal => "=",
        CompareOp::NotEqual => "!=",
    }
}

fn error(column: usize, message: impl Into<String>) -> FilterError {
    FilterError {
        column,
        message: message.into(),
    }
}

fn is_word_char(c: char) -> bool {
    !c.is_whitespace() && !matches!(c, '(' | ')' | ',' | '<' | '>' | '=' | '!' | '"')
}

fn tokenize(input: &str) -> Result<Vec<Token>, FilterError> {
    let chars: Vec<char> = input.chars().collect();
    let mut tokens = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let column = i + 1;
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        let next = chars.get(i + 1).copied();
        let (kind, length) = match c {
            '(' => (TokenKind::LeftParen, 1),
            ')' => (TokenKind::RightParen, 1),
            ',' => (TokenKind::Comma, 1),
            '<' if next == Some('=') => (TokenKind::Op(CompareOp::LessEqual), 2),
            '<' => (TokenKind::Op(CompareOp::Less), 1),
            '>' if next == Some('=') => (TokenKind::Op(CompareOp::GreaterEqual), 2),
            '>' => (TokenKind::Op(CompareOp::Greater), 1),
            '=' if next == Some('=') => (TokenKind::Op(CompareOp::Equal), 2),
            '=' => (TokenKind::Op(CompareOp::Equal), 1),
            '!' if next == Some('=') => (TokenKind::Op(CompareOp::NotEqual), 2),
            '!' => return Err(error(column, "`!` must be followed by `=`")),
            '"' => {
                let Some(end) = chars[i + 1..].iter().position(|&c| c == '"') else {
                    return Err(error(column, "unclosed quote"));
                };
                let text: String = chars[i + 1..i + 1 + end].iter().collect();
                (TokenKind::Quoted(text.to_lowercase()), end + 2)
            }
            _ => {
                let length = chars[i..].iter().take_while(|&&c| is_word_char(c)).count();
                let word: String = chars[i..i + length].iter().collect();
                (TokenKind::Word(word), length)
            }
        };
        tokens.push(Token { kind, column });
        i += length;
    }
    Ok(tokens)
}

struct Parser {
    tokens: Vec<Token>,
    position: usize,
    end_column: usize,
}

fn is_keyword(token: Option<&Token>, keyword: &str) -> bool {
    matches!(token, Some(Token { kind: TokenKind::Word(word), .. }) if word.eq_ignore_ascii_case(keyword))
}

impl Parser {
    fn peek(&self) -> Option<&Token> {
        self.tokens.get(self.position)
    }

    fn peek_at(&self, offset: usize) -> Option<&Token> {
        self.tokens.get(self.position + offset)
    }

    fn column(&self) -> usize {
        self.peek().map_or(self.end_column, |token| token.column)
    }

    fn advance(&mut self) -> Option<Token> {
        let token = self.tokens.get(self.position).cloned();
        self.position += 1;
        token
    }

    fn parse_or(&mut self) -> Result<Expr, FilterError> {
        let mut left = self.parse_and()?;
        while is_keyword(self.peek(), "or") {
            self.advance();
            let right = self.parse_and()?;
            left = Expr::Or(Box::new(left), Box::new(right));
        }
        Ok(left)
    }

    fn starts_term(&self) -> bool {
        match self.peek() {
            None => false,
            Some(token) => match &token.kind {
                TokenKind::RightParen | TokenKind::Comma | TokenKind::Op(_) => false,
                TokenKind::Word(word) => !word.eq_ignore_ascii_case("or"),
                _ => true,
            },
        }
    }

    fn parse_and(&mut self) -> Result<Expr, FilterError> {
        let mut left = self.parse_not()?;
        loop {
            if is_keyword(self.peek(), "and") {
                self.advance();
            } else if !self.starts_term() {
                break;
            }
            let right = self.parse_not()?;
            left = Expr::And(Box::new(left), Box::new(right));
        }
        Ok(left)
    }

    fn parse_not(&mut self) -> Result<Expr, FilterError> {
        if is_keyword(self.peek(), "not") {
            self.advance();
            let inner = self.parse_not()?;
            return Ok(Expr::Not(Box::new(inner)));
        }
        self.parse_primary()
    }

    fn parse_primary(&mut self) -> Result<Expr, FilterError> {
        let column = self.column();
        let Some(token) = self.advance() else {
            return Err(error(column, "expected a term, found the end"));
        };
        match token.kind {
            TokenKind::LeftParen => {
                let inner = self.parse_or()?;
                match self.advance() {
                    Some(Token {
                        kind: TokenKind::RightParen,
                        ..
                    }) => Ok(inner),
                    Some(other) => Err(error(
                        other.column,
                        format!("expected `)`, found {}", other.kind),
                    )),
                    None => Err(error(token.column, "unclosed `(`")),
                }
            }
            TokenKind::Quoted(text) => Ok(Expr::FreeText(text)),
            TokenKind::Word(word) => {
                let next_is_comparison =
                    matches!(self.peek().map(|t| &t.kind), Some(TokenKind::Op(_)))
                        || is_keyword(self.peek(), "in")
                        || (is_keyword(self.peek(), "not") && is_keyword(self.peek_at(1), "in"));
                if !next_is_comparison {
                    if ["and", "or"].iter().any(|k| word.eq_ignore_ascii_case(k)) {
                        return Err(error(
                            token.column,
                            format!("`{word}` needs a term before it"),
                        ));
                    }
                    return Ok(Expr::FreeText(word.to_lowercase()));
                }
                let field = lookup_field(&word).ok_or_else(|| {
                    let names: Vec<&str> = FIELD_NAMES.iter().map(|(name, _)| *name).collect();
                    error(
                        token.column,
                        format!("unknown field `{word}` (fields: {})", names.join(", ")),
                    )
                })?;
                self.parse_comparison(field)
            }
            other => Err(error(
                token.column,
                format!("expected a term, found {other}"),
            )),
        }
    }

    fn parse_comparison(&mut self, field: Field) -> Result<Expr, FilterError> {
        let negated = is_keyword(self.peek(), "not");
        if negated {
            self.advance();
        }
        if is_keyword(self.peek(), "in") {
            self.advance();
            let list = self.parse_list(field)?;
            let expr = Expr::In(field, list);
            return Ok(if negated {
                Expr::Not(Box::new(expr))
            } else {
                expr
            });
        }
        let Some(Token {
            kind: TokenKind::Op(op),
            ..
        }) = self.advance()
        else {
            return Err(error(self.column(), "expected a comparison operator"));
        };
        let value = self.parse_value(field)?;
        Ok(Expr::Compare(field, op, value))
    }

    fn parse_list(&mut self, field: Field) -> Result<Vec<Value>, FilterError> {
        let column = self.column();
        match self.advance() {
            Some(Token {
                kind: TokenKind::LeftParen,
                ..
            }) => {}
            _ => return Err(error(column, "expected `(` after `in`")),
        }
        let mut values = vec![self.parse_value(field)?];
        loop {
            let column = self.column();
            match self.advance() {
                Some(Token {
                    kind: TokenKind::Comma,
                    ..
                }) => values.push(self.parse_value(field)?),
                Some(Token {
                    kind: TokenKind::RightParen,
                    ..
                }) => return Ok(values),
                Some(other) => {
                    return Err(error(
                        other.column,
                        format!("expected `,` or `)`, found {}", other.kind),
                    ))
                }
                None => return Err(error(column, "unclosed `(` of `in`")),
            }
        }
    }

    fn parse_value(&mut self, field: Field) -> Result<Value, FilterError> {
        let column = self.column();
        let Some(token) = self.advance() else {
            return Err(error(column, "expected a value, found the end"));
        };
        let text = match &token.kind {
            TokenKind::Word(word) => word.clone(),
            TokenKind::Quoted(text) => text.clone(),
            other => {
                return Err(error(
                    token.column,
                    format!("expected a value, found {other}"),
                ))
            }
        };
        match field {
            Field::Text(_) => Ok(Value::Text(text.to_lowercase())),
            Field::Numeric(NumericField::Date) => parse_date(&text)
                .or_else(|| text.parse::<f64>().ok().filter(|n| n.is_finite()))
                .map(Value::Number)
                .ok_or_else(|| error(token.column, format!("`{text}` is not a date (YYYY-MM-DD)"))),
            Field::Numeric(_) => match text.parse::<f64>() {
                Ok(number) if number.is_finite() => Ok(Value::Number(number)),
                _ => Err(error(token.column, format!("`{text}` is not a number"))),
            },
        }
    }
}

/// The field of a name (case-insensitive).
pub fn lookup_field(name: &str) -> Option<Field> {
    FIELD_NAMES
        .iter()
        .find(|(known, _)| known.eq_ignore_ascii_case(name))
        .map(|(_, field)| *field)
}

/// Unix seconds of midnight UTC of a `YYYY-MM-DD` date ([`crate::store::parse_utc_date`]).
pub fn parse_date(text: &str) -> Option<f64> {
    crate::store::parse_utc_date(text)
}

/// Parses a filter; the empty (or blank) filter is `None` (every run passes).
pub fn parse_filter(input: &str) -> Result<Option<Expr>, FilterError> {
    let tokens = tokenize(input)?;
    if tokens.is_empty() {
        return Ok(None);
    }
    let mut parser = Parser {
        tokens,
        position: 0,
        end_column: input.chars().count() + 1,
    };
    let expr = parser.parse_or()?;
    if let Some(token) = parser.peek() {
        return Err(error(
            token.column,
            format!("unexpected {} (missing `and`/`or`?)", token.kind),
        ));
    }
    Ok(Some(expr))
}

fn compare_values(field_value: &Value, op: CompareOp, literal: &Value) -> bool {
    match (field_value, literal) {
        (Value::Number(a), Value::Number(b)) => a.partial_cmp(b).is_some_and(|o| op.holds(o)),
        (Value::Text(a), Value::Text(b)) => op.holds(a.as_str().cmp(b.as_str())),
        _ => false,
    }
}

fn field_values(subject: &dyn FilterSubject, field: Field) -> Vec<Value> {
    match field {
        Field::Numeric(numeric) => subject
            .number(numeric)
            .map(Value::Number)
            .into_iter()
            .collect(),
        Field::Text(text) => subject.texts(text).into_iter().map(Value::Text).collect(),
    }
}

impl Expr {
    /// Whether a run passes the filter.
    pub fn matches(&self, subject: &dyn FilterSubject) -> bool {
        match self {
            Expr::And(a, b) => a.matches(subject) && b.matches(subject),
            Expr::Or(a, b) => a.matches(subject) || b.matches(subject),
            Expr::Not(inner) => !inner.matches(subject),
            Expr::FreeText(needle) => subject.contains_text(needle),
            Expr::Compare(field, CompareOp::NotEqual, literal) => {
                // `tag!=x`: no value equals x (and the value exists).
                let values = field_values(subject, *field);
                !values.is_empty()
                    && !values
                        .iter()
                        .any(|value| compare_values(value, CompareOp::Equal, literal))
            }
            Expr::Compare(field, op, literal) => field_values(subject, *field)
                .iter()
                .any(|value| compare_values(value, *op, literal)),
            Expr::In(field, literals) => {
                let values = field_values(subject, *field);
                literals.iter().any(|literal| {
                    values
                        .iter()
                        .any(|value| compare_values(value, CompareOp::Equal, literal))
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Run {
        ape: Option<f64>,
        id: f64,
        date: f64,
        dataset: &'static str,
        status: &'static str,
        tags: Vec<&'static str>,
        local_ba: Vec<&'static str>,
        notes: &'static str,
    }

    impl FilterSubject for Run {
        fn number(&self, field: NumericField) -> Option<f64> {
            match field {
                NumericField::Ape => self.ape,
                NumericField::Id => Some(self.id),
                NumericField::Date => Some(self.date),
                _ => None,
            }
        }
        fn texts(&self, field: TextField) -> Vec<String> {
            let list: Vec<&str> = match field {
                TextField::Dataset => vec![self.dataset],
                TextField::Status => vec![self.status],
                TextField::Tag => self.tags.clone(),
                TextField::Task(1) => self.local_ba.clone(),
                _ => vec![],
            };
            list.into_iter().map(str::to_string).collect()
        }
        fn contains_text(&self, needle: &str) -> bool {
            self.tags.iter().any(|t| t.contains(needle))
                || self.notes.contains(needle)
                || self.dataset.contains(needle)
        }
    }

    fn run_a() -> Run {
        Run {
            ape: Some(0.015),
            id: 3.0,
            date: parse_date("2026-12-13").expect("date") + 3600.0,
            dataset: "fr1_rpy",
            status: "done",
            tags: vec!["baseline"],
            local_ba: vec!["dl", "dogleg"],
            notes: "fast one",
        }
    }

    fn run_b() -> Run {
        Run {
            ape: None,
            id: 9.0,
            dataset: "desk",
            status: "failed",
            local_ba: vec!["lm", "lmc"],
            ..Run::default()
        }
    }

    fn matches(filter: &str, run: &Run) -> bool {
        parse_filter(filter)
            .expect("parses")
            .expect("not empty")
            .matches(run)
    }

    #[test]
    fn the_example_expression() {
        assert!(matches("ape<0.02 and local_ba=dl", &run_a()));
        assert!(!matches("ape<0.01 and local_ba=dl", &run_a()));
        assert!(!matches("ape<0.02 and local_ba=dl", &run_b()));
    }

    #[test]
    fn every_comparison_operator() {
        let a = run_a();
        for (filter, expected) in [
            ("id<3", false),
            ("id<4", true),
            ("id<=3", true),
            ("id<=2.9", false),
            ("id>2", true),
            ("id>3", false),
            ("id>=3", true),
            ("id>=3.5", false),
            ("id=3", true),
            ("id==3", true),
            ("id=4", false),
            ("id!=4", true),
            ("id!=3", false),
            ("status=DONE", true),
            ("status!=done", false),
            ("status<e", true),
            ("status>=e", false),
            ("dataset in (desk, fr1_rpy)", true),
            ("dataset in (desk)", false),
            ("dataset not in (desk)", true),
            ("id in (1, 2, 3)", true),
            ("date>=2026-12-13", true),
            ("date<2026-12-13", false),
            ("date<2026-12-14", true),
            ("tag=baseline", true),
            ("tag!=baseline", false),
        ] {
            assert_eq!(matches(filter, &a), expected, "{filter}");
        }
    }

    #[test]
    fn missing_values_make_comparisons_false() {
        let b = run_b();
        assert!(!matches("ape<1", &b));
        assert!(!matches("ape>=0", &b));
        assert!(!matches("ape!=0", &b));
        assert!(matches("not ape<1", &b));
        assert!(!matches("tag!=x", &b), "no tags: no value to differ");
    }

    #[test]
    fn precedence_not_binds_tighter_than_and_than_or() {
        // or is lowest: a or (b and c)
        assert_eq!(
            parse_filter("x or y and z").expect("parses"),
            Some(Expr::Or(
                Box::new(Expr::FreeText("x".into())),
                Box::new(Expr::And(
                    Box::new(Expr::FreeText("y".into())),
                    Box::new(Expr::FreeText("z".into()))
                ))
            ))
        );
        // not applies to the next term only
        assert_eq!(
            parse_filter("not x and y").expect("parses"),
            Some(Expr::And(
                Box::new(Expr::Not(Box::new(Expr::FreeText("x".into())))),
                Box::new(Expr::FreeText("y".into()))
            ))
        );
        let a = run_a();
        assert!(matches("status=failed or id=3 and ape<0.02", &a));
        assert!(!matches("(status=failed or id=3) and ape<0.01", &a));
        assert!(matches("not (status=failed or id=4)", &a));
        assert!(matches("not not id=3", &a));
    }

    #[test]
    fn bare_words_are_free_text_and_adjacent_terms_are_and() {
        let a = run_a();
        assert!(matches("baseline", &a));
        assert!(matches("FAST", &a), "notes, case-insensitive");
        assert!(matches("rpy", &a), "dataset");
        assert!(matches("\"fast one\"", &a));
        assert!(!matches("\"one fast\"", &a));
        assert!(matches("baseline ape<0.02", &a));
        assert!(!matches("baseline ape<0.01", &a));
        assert!(!matches("nothing", &a));
        assert_eq!(parse_filter("   ").expect("parses"), None);
    }

    #[test]
    fn method_fields_match_any_spelling() {
        assert!(matches("local_ba=dogleg", &run_a()));
        assert!(matches("local_ba in (gn, dl)", &run_a()));
        assert!(matches("local_ba=lmc", &run_b()));
        assert!(!matches("local_ba=dl", &run_b()));
    }

    fn error_of(filter: &str) -> FilterError {
        parse_filter(filter).expect_err("must not parse")
    }

    #[test]
    fn errors_name_the_column() {
        let e = error_of("ape<0.02 and speed>3");
        assert_eq!(e.column, 14);
        assert!(e.message.contains("unknown field `speed`"), "{e}");
        assert_eq!(error_of("ape<").column, 5);
        assert!(error_of("ape<").message.contains("end"));
        assert_eq!(error_of("ape<abc").column, 5);
        assert!(error_of("ape<abc").message.contains("not a number"));
        assert_eq!(error_of("(ape<1").column, 1);
        assert!(error_of("(ape<1").message.contains("unclosed"));
        assert_eq!(error_of("ape<1)").column, 6);
        assert_eq!(error_of("ape<1 and").column, 10);
        assert_eq!(error_of("or x").column, 1);
        assert_eq!(error_of("x ! y").column, 3);
        assert_eq!(error_of("say \"hi").column, 5);
        assert!(error_of("say \"hi").message.contains("unclosed quote"));
        assert_eq!(error_of("date<2026-13-01").column, 6);
        assert_eq!(error_of("id in 3").column, 7);
        assert_eq!(error_of("id in (1 2)").column, 10);
        assert_eq!(error_of("id >").column, 5);
        assert_eq!(error_of("x < 3").column, 1, "unknown field x");
        assert_eq!(error_of("=3").column, 1);
    }

    #[test]
    fn dates_are_unix_midnight_utc() {
        assert_eq!(parse_date("1970-01-01"), Some(0.0));
        assert_eq!(parse_date("2000-03-01"), Some(951_868_800.0));
        assert_eq!(parse_date("2026-02-30x"), None);
        assert_eq!(parse_date("2026-1"), None);
        assert_eq!(parse_date("2026-02-31"), None, "no such day");
        assert_eq!(
            parse_date("2024-02-29"),
            Some(1_709_164_800.0),
            "a leap day"
        );
        assert_eq!(parse_date("2026-13-01"), None);
    }
}
