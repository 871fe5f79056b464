//! A validator for the OpenAPI 3.0 schema objects `openapi.yaml` uses, for `spec::check`.
//!
//! It replaced the `jsonschema` crate (issue 26: with reqwest, about 75 crates more to build
//! for every `cargo test`). It knows the keywords the spec uses and refuses a schema with any
//! other, so a keyword added to the spec is validated or noticed, never skipped: `type`
//! (`integer` is a number without a fraction), `nullable`, `enum`, `properties`, `required`,
//! `additionalProperties`, `items`, `minItems`/`maxItems`, `minLength`/`maxLength`, `pattern`,
//! `minimum`/`maximum` with `exclusiveMinimum`/`exclusiveMaximum` (3.0's booleans or 3.1's
//! numbers), `allOf`/`anyOf`/`oneOf` and `$ref` to `#/components/schemas/`. `description`,
//! `default`, `example`, `format` and `title` are annotations.

use serde_json::Value;

const ANNOTATIONS: [&str; 7] = [
    "description",
    "default",
    "example",
    "format",
    "title",
    "deprecated",
    "readOnly",
];

const KEYWORDS: [&str; 19] = [
    "$ref",
    "type",
    "nullable",
    "enum",
    "properties",
    "required",
    "additionalProperties",
    "items",
    "minItems",
    "maxItems",
    "minLength",
    "maxLength",
    "pattern",
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "exclusiveMaximum",
    "allOf",
    "anyOf",
];

/// Every way `value` breaks `schema` (empty when it conforms), each naming where in the value
/// (`$.hits[0].take`) and which keyword; `spec` resolves `$ref`s.
pub fn errors(spec: &Value, schema: &Value, value: &Value) -> Vec<String> {
    errors_at(spec, schema, value, "$")
}

fn check(spec: &Value, schema: &Value, value: &Value, at: &str, out: &mut Vec<String>) {
    let Some(s) = schema.as_object() else {
        panic!("{at}: a schema that is not an object: {schema}");
    };
    for k in s.keys() {
        assert!(
            KEYWORDS.contains(&k.as_str()) || k == "oneOf" || ANNOTATIONS.contains(&k.as_str()),
            "{at}: schema keyword `{k}` is not one this validator checks (tests/api/schema.rs)"
        );
    }
    if let Some(r) = s.get("$ref").and_then(Value::as_str) {
        let name = r
            .strip_prefix("#/components/schemas/")
            .unwrap_or_else(|| panic!("{at}: a $ref outside #/components/schemas/: {r}"));
        let target = &spec["components"]["schemas"][name];
        assert!(!target.is_null(), "{at}: $ref to a missing schema {r}");
        check(spec, target, value, at, out);
        return;
    }
    if value.is_null() && s.get("nullable") == Some(&Value::Bool(true)) {
        return;
    }
    if let Some(t) = s.get("type").and_then(Value::as_str) {
        if !has_type(value, t) {
            out.push(format!("{at}: {} is not of type {t}", short(value)));
            return;
        }
    }
    if let Some(options) = s.get("enum").and_then(Value::as_array) {
        if !options.contains(value) {
            out.push(format!("{at}: {} is not one of {options:?}", short(value)));
        }
    }
    combinators(spec, s, value, at, out);
    match value {
        Value::Object(map) => object(spec, s, map, at, out),
        Value::Array(items) => array(spec, s, items, at, out),
        Value::String(text) => string(s, text, at, out),
        Value::Number(n) => number(s, n.as_f64().unwrap(), at, out),
        _ => {}
    }
}

fn has_type(value: &Value, t: &str) -> bool {
    match t {
        "object" => value.is_object(),
        "array" => value.is_array(),
        "string" => value.is_string(),
        "boolean" => value.is_boolean(),
        "number" => value.is_number(),
        "integer" => value.as_f64().is_some_and(|x| x.fract() == 0.0),
        other => panic!("an unknown type `{other}` in the spec"),
    }
}

fn combinators(
    spec: &Value,
    s: &serde_json::Map<String, Value>,
    value: &Value,
    at: &str,
    out: &mut Vec<String>,
) {
    for sub in s
        .get("allOf")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        check(spec, sub, value, at, out);
    }
    for (keyword, wanted) in [("anyOf", None), ("oneOf", Some(1))] {
        let Some(subs) = s.get(keyword).and_then(Value::as_array) else {
            continue;
        };
        let matching = subs
            .iter()
            .filter(|sub| errors_at(spec, sub, value, at).is_empty())
            .count();
        let fine = match wanted {
            Some(n) => matching == n,
            None => matching >= 1,
        };
        if !fine {
            out.push(format!(
                "{at}: {keyword}: {matching} of {} alternatives match {}",
                subs.len(),
                short(value)
            ));
        }
    }
}

fn errors_at(spec: &Value, schema: &Value, value: &Value, at: &str) -> Vec<String> {
    let mut out = Vec::new();
    check(spec, schema, value, at, &mut out);
    out
}

fn object(
    spec: &Value,
    s: &serde_json::Map<String, Value>,
    map: &serde_json::Map<String, Value>,
    at: &str,
    out: &mut Vec<String>,
) {
    let empty = serde_json::Map::new();
    let props = s
        .get("properties")
        .and_then(Value::as_object)
        .unwrap_or(&empty);
    for r in s
        .get("required")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        let r = r.as_str().unwrap();
        if !map.contains_key(r) {
            out.push(format!("{at}: `{r}` is required and missing"));
        }
    }
    for (k, v) in map {
        let here = format!("{at}.{k}");
        match (props.get(k), s.get("additionalProperties")) {
            (Some(p), _) => check(spec, p, v, &here, out),
            (None, Some(Value::Bool(false))) => {
                out.push(format!("{here}: a property the schema does not allow"))
            }
            (None, Some(extra @ Value::Object(_))) => check(spec, extra, v, &here, out),
            (None, _) => {}
        }
    }
}

fn array(
    spec: &Value,
    s: &serde_json::Map<String, Value>,
    items: &[Value],
    at: &str,
    out: &mut Vec<String>,
) {
    let n = items.len() as u64;
    if let Some(min) = s.get("minItems").and_then(Value::as_u64) {
        if n < min {
            out.push(format!("{at}: {n} items, fewer than minItems {min}"));
        }
    }
    if let Some(max) = s.get("maxItems").and_then(Value::as_u64) {
        if n > max {
            out.push(format!("{at}: {n} items, more than maxItems {max}"));
        }
    }
    if let Some(item) = s.get("items") {
        for (i, v) in items.iter().enumerate() {
            check(spec, item, v, &format!("{at}[{i}]"), out);
        }
    }
}

fn string(s: &serde_json::Map<String, Value>, text: &str, at: &str, out: &mut Vec<String>) {
    let n = text.chars().count() as u64;
    if let Some(min) = s.get("minLength").and_then(Value::as_u64) {
        if n < min {
            out.push(format!("{at}: {n} characters, fewer than minLength {min}"));
        }
    }
    if let Some(max) = s.get("maxLength").and_then(Value::as_u64) {
        if n > max {
            out.push(format!("{at}: {n} characters, more than maxLength {max}"));
        }
    }
    if let Some(p) = s.get("pattern").and_then(Value::as_str) {
        let re = regex::Regex::new(p).unwrap_or_else(|e| panic!("{at}: pattern {p}: {e}"));
        if !re.is_match(text) {
            out.push(format!("{at}: {text:?} does not match {p}"));
        }
    }
}

fn number(s: &serde_json::Map<String, Value>, x: f64, at: &str, out: &mut Vec<String>) {
    // 3.0: `exclusiveMinimum: true` makes `minimum` exclusive; 3.1: a number, the bound itself.
    let bound = |inclusive: &str, exclusive: &str| -> Option<(f64, bool)> {
        match (s.get(inclusive).and_then(Value::as_f64), s.get(exclusive)) {
            (_, Some(Value::Number(e))) => Some((e.as_f64().unwrap(), true)),
            (Some(b), Some(Value::Bool(e))) => Some((b, *e)),
            (Some(b), _) => Some((b, false)),
            (None, _) => None,
        }
    };
    if let Some((min, exclusive)) = bound("minimum", "exclusiveMinimum") {
        if x < min || (exclusive && x == min) {
            out.push(format!("{at}: {x} is below the minimum {min}"));
        }
    }
    if let Some((max, exclusive)) = bound("maximum", "exclusiveMaximum") {
        if x > max || (exclusive && x == max) {
            out.push(format!("{at}: {x} is above the maximum {max}"));
        }
    }
}

fn short(v: &Value) -> String {
    let t = v.to_string();
    if t.chars().count() > 80 {
        format!("{}...", t.chars().take(77).collect::<String>())
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::errors;
    use serde_json::json;

    fn spec() -> serde_json::Value {
        json!({"components": {"schemas": {
            "Hit": {
                "type": "object",
                "required": ["take", "distance"],
                "additionalProperties": false,
                "properties": {
                    "take": {"type": "integer", "minimum": 0},
                    "distance": {"type": "number", "minimum": 0, "exclusiveMinimum": true},
                    "name": {"type": "string", "nullable": true, "pattern": "^[a-z]+$", "maxLength": 8},
                    "kind": {"type": "string", "enum": ["walk", "run"]},
                    "parts": {"type": "array", "minItems": 1, "maxItems": 2, "items": {"type": "string"}}
                }
            },
            "Hits": {"type": "object", "properties": {"hits": {"type": "array", "items": {"$ref": "#/components/schemas/Hit"}}}}
        }}})
    }

    fn check(v: serde_json::Value) -> Vec<String> {
        let s = spec();
        errors(&s, &json!({"$ref": "#/components/schemas/Hits"}), &v)
    }

    #[test]
    fn a_conforming_value_has_no_errors() {
        let e = check(json!({"hits": [
            {"take": 3, "distance": 0.5, "name": null, "kind": "walk", "parts": ["arms"]},
            {"take": 0, "distance": 2.0, "name": "abc"}
        ]}));
        assert!(e.is_empty(), "{e:?}");
    }

    #[test]
    fn each_keyword_catches_what_breaks_it() {
        for (bad, keyword) in [
            (json!({"take": 1.5, "distance": 1}), "type integer"),
            (json!({"take": -1, "distance": 1}), "minimum"),
            (json!({"take": 1, "distance": 0}), "minimum"),
            (json!({"take": 1}), "required"),
            (
                json!({"take": 1, "distance": 1, "extra": 1}),
                "does not allow",
            ),
            (
                json!({"take": 1, "distance": 1, "name": "ABC"}),
                "does not match",
            ),
            (
                json!({"take": 1, "distance": 1, "name": "abcdefghi"}),
                "maxLength",
            ),
            (json!({"take": 1, "distance": 1, "kind": "jump"}), "one of"),
            (json!({"take": 1, "distance": 1, "parts": []}), "minItems"),
            (
                json!({"take": 1, "distance": 1, "parts": ["a", "b", "c"]}),
                "maxItems",
            ),
            (
                json!({"take": 1, "distance": 1, "parts": [1]}),
                "type string",
            ),
            (json!({"take": "1", "distance": 1}), "type integer"),
        ] {
            let e = check(json!({"hits": [bad.clone()]}));
            assert!(
                e.len() == 1 && e[0].contains(keyword) && e[0].starts_with("$.hits[0]"),
                "{bad}: {e:?}"
            );
        }
    }

    #[test]
    #[should_panic(expected = "is not one this validator checks")]
    fn a_keyword_it_does_not_know_is_refused() {
        let s = spec();
        errors(&s, &json!({"type": "string", "const": "x"}), &json!("x"));
    }
}
