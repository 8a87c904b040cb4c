//! Validation helpers: finite numbers in ranges, identifiers, text sizes.

use super::Invalid;

/// `v` is finite and inside `[min, max]`.
pub fn range(field: &str, v: f64, min: f64, max: f64) -> Result<f64, Invalid> {
    if !v.is_finite() {
        return Err(Invalid::new(
            field,
            format!("must be a finite number, got {v}"),
        ));
    }
    if v < min || v > max {
        return Err(Invalid::new(field, format!("{v} is outside {min}..={max}")));
    }
    Ok(v)
}

/// A state of charge, as a fraction 0..1.
pub fn soc(field: &str, v: f64) -> Result<f64, Invalid> {
    range(field, v, 0.0, 1.0)
}

/// A WGS84 position.
pub fn position(lat: f64, lon: f64) -> Result<(f64, f64), Invalid> {
    Ok((
        range("lat", lat, -90.0, 90.0)?,
        range("lon", lon, -180.0, 180.0)?,
    ))
}

/// An identifier a client may choose: 1–64 of `[A-Za-z0-9_.-]`, but not
/// `.` or `..`: an id is a path segment (`/v1/bikes/{id}/commands`), and
/// HTTP clients resolve those two away (`/v1/bikes/../commands` is sent as
/// `/v1/commands`), so such a bike or rider could never be reached.
pub fn ident(field: &str, v: &str) -> Result<(), Invalid> {
    if v == "." || v == ".." {
        return Err(Invalid::new(
            field,
            "may not be `.` or `..` (a path segment clients resolve away)",
        ));
    }
    let ok = !v.is_empty()
        && v.len() <= 64
        && v.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(Invalid::new(
            field,
            "must be 1 to 64 characters of A-Z a-z 0-9 _ . -",
        ))
    }
}

/// Free text of at most `max` characters without control characters.
///
/// Characters (Unicode scalar values), not bytes: openapi.yaml bounds these
/// fields with `maxLength`, which JSON Schema counts in characters, so a
/// 200-character name in a non-Latin script (up to 800 UTF-8 bytes) is valid
/// by the spec, and counting bytes refused it. The body limit still bounds
/// the bytes.
pub fn text(field: &str, v: &str, max: usize) -> Result<(), Invalid> {
    if v.chars().count() > max {
        return Err(Invalid::new(field, format!("longer than {max} characters")));
    }
    if v.chars()
        .any(|c| c.is_control() && c != '\n' && c != '\r' && c != '\t')
    {
        return Err(Invalid::new(field, "contains control characters"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_nan_infinity_and_out_of_range() {
        assert!(soc("soc", f64::NAN).is_err());
        assert!(soc("soc", f64::INFINITY).is_err());
        assert!(soc("soc", 1.01).is_err());
        assert!(soc("soc", -0.01).is_err());
        assert_eq!(soc("soc", 0.5).unwrap(), 0.5);
        assert!(position(91.0, 0.0).is_err());
        assert!(position(0.0, -181.0).is_err());
    }

    #[test]
    fn text_is_bounded_in_characters() {
        assert!(text("name", &"é".repeat(200), 200).is_ok());
        assert!(text("name", &"é".repeat(201), 200).is_err());
        assert!(text("name", "a\u{0}b", 200).is_err());
    }

    #[test]
    fn identifiers_are_short_and_plain() {
        assert!(ident("id", "bike-1").is_ok());
        assert!(ident("id", "").is_err());
        assert!(ident("id", "a b").is_err());
        assert!(ident("id", &"x".repeat(65)).is_err());
    }
}
