//! The fleet's private CA and the certificates it issues (X.509 v3, ECDSA P-256, rcgen on ring).

use rcgen::{
    BasicConstraints, Certificate, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use time::{Date, OffsetDateTime};
use wmwatch_proto::FleetId;

/// A certificate that could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PkiError {
    /// Today plus the days of validity (and a year more, for the CA) is past the calendar's end.
    #[error("{days} days of validity (the CA's a year more) end past the last date a certificate can hold")]
    Validity {
        /// The days asked for.
        days: u32,
    },
    /// rcgen failed on a key, a name or the signature.
    #[error("{what}")]
    Rcgen {
        /// What was being made (`CA key`, a common name, ...).
        what: String,
        /// rcgen's error.
        #[source]
        source: rcgen::Error,
    },
}

fn rcgen_err(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> PkiError {
    move |source| PkiError::Rcgen { what: what.into(), source }
}

/// Midnight UTC of `today` plus `days` (None past the calendar's end).
fn midnight_after(today: Date, days: i64) -> Option<OffsetDateTime> {
    let day = i32::try_from(i64::from(today.to_julian_day()).checked_add(days)?).ok()?;
    Some(Date::from_julian_day(day).ok()?.midnight().assume_utc())
}

/// Midnight UTC of today plus `days`, as a certificate time, for certificates valid `asked` days.
fn midnight_in(days: i64, asked: u32) -> Result<OffsetDateTime, PkiError> {
    midnight_after(OffsetDateTime::now_utc().date(), days).ok_or(PkiError::Validity { days: asked })
}

/// A certificate and its private key, both PEM.
#[derive(Debug, Clone)]
pub struct Issued {
    /// The certificate.
    pub cert_pem: String,
    /// Its private key (keep it on its host only).
    pub key_pem: String,
}

/// The fleet's CA: valid from yesterday for a year more than the certificates it issues, which
/// are valid from yesterday for `days` (yesterday, so a host whose clock is a little behind
/// accepts them).
pub struct Ca {
    cert: Certificate,
    key: KeyPair,
    days: u32,
}

impl std::fmt::Debug for Ca {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ca").field("days", &self.days).finish_non_exhaustive()
    }
}

impl Ca {
    /// A new CA for `fleet` (common name `wmwatch <fleet> CA`), whose certificates are valid
    /// for `days`.
    pub fn generate(fleet: &FleetId, days: u32) -> Result<Ca, PkiError> {
        let key = KeyPair::generate().map_err(rcgen_err("CA key"))?;
        let mut ca = CertificateParams::default();
        ca.distinguished_name = DistinguishedName::new();
        ca.distinguished_name.push(DnType::CommonName, format!("wmwatch {fleet} CA"));
        ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
        (ca.not_before, ca.not_after) = (midnight_in(-1, days)?, midnight_in(i64::from(days) + 365, days)?);
        let cert = ca.self_signed(&key).map_err(rcgen_err("CA certificate"))?;
        Ok(Ca { cert, key, days })
    }

    /// The CA's own certificate and key.
    pub fn issued(&self) -> Issued {
        Issued { cert_pem: self.cert.pem(), key_pem: self.key.serialize_pem() }
    }

    /// A certificate for `common_name`, with `sans` as subject alternative names (DNS names or
    /// IPs) and the extended key usages `purposes`.
    pub fn issue(
        &self,
        common_name: &str,
        sans: Vec<String>,
        purposes: &[ExtendedKeyUsagePurpose],
    ) -> Result<Issued, PkiError> {
        let key = KeyPair::generate().map_err(rcgen_err("key"))?;
        let mut p = CertificateParams::new(sans).map_err(rcgen_err("subject alternative names"))?;
        p.distinguished_name = DistinguishedName::new();
        p.distinguished_name.push(DnType::CommonName, common_name);
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        p.extended_key_usages = purposes.to_vec();
        (p.not_before, p.not_after) = (midnight_in(-1, self.days)?, midnight_in(i64::from(self.days), self.days)?);
        let cert = p.signed_by(&key, &self.cert, &self.key).map_err(rcgen_err(common_name))?;
        Ok(Issued { cert_pem: cert.pem(), key_pem: key.serialize_pem() })
    }
}

#[cfg(test)]
mod tests {
    use time::Month;

    use super::*;

    fn date(y: i32, m: Month, d: u8) -> Date {
        Date::from_calendar_date(y, m, d).unwrap()
    }

    #[test]
    fn validity_counts_calendar_days_to_midnight_utc() {
        // Dates by hand: across a leap day, a year end, and 825 days (Python's datetime:
        // date(2025, 1, 1) + timedelta(825) == date(2027, 4, 6)).
        let at = |d: Date| d.midnight().assume_utc();
        assert_eq!(midnight_after(date(2024, Month::February, 28), 1), Some(at(date(2024, Month::February, 29))));
        assert_eq!(midnight_after(date(2023, Month::December, 31), 1), Some(at(date(2024, Month::January, 1))));
        assert_eq!(midnight_after(date(2024, Month::March, 1), -1), Some(at(date(2024, Month::February, 29))));
        assert_eq!(midnight_after(date(2025, Month::January, 1), 825), Some(at(date(2027, Month::April, 6))));
        assert_eq!(midnight_after(date(2025, Month::January, 1), 825).unwrap().offset(), time::UtcOffset::UTC);
        assert_eq!(midnight_after(date(2025, Month::January, 1), i64::from(u32::MAX)), None);
    }

    #[test]
    fn a_validity_past_the_calendar_is_an_error() {
        let fleet: FleetId = "site-a".parse().unwrap();
        assert!(matches!(Ca::generate(&fleet, u32::MAX), Err(PkiError::Validity { days: u32::MAX })));
    }

    #[test]
    fn the_ca_issues_pem_certificates_and_keys() {
        let fleet: FleetId = "site-a".parse().unwrap();
        let ca = Ca::generate(&fleet, 30).unwrap();
        let own = ca.issued();
        assert!(own.cert_pem.starts_with("-----BEGIN CERTIFICATE-----"), "{}", own.cert_pem);
        assert!(own.key_pem.starts_with("-----BEGIN PRIVATE KEY-----"), "{}", own.key_pem);
        let leaf = ca.issue("robots.host-a", vec![], &[ExtendedKeyUsagePurpose::ClientAuth]).unwrap();
        assert!(leaf.cert_pem.starts_with("-----BEGIN CERTIFICATE-----"));
        assert_ne!(leaf.cert_pem, own.cert_pem);
        assert_ne!(leaf.key_pem, own.key_pem);
        let router = ca.issue("wmwatch-router", vec!["10.0.0.1".into(), "router.example".into()], &[]).unwrap();
        assert!(router.cert_pem.starts_with("-----BEGIN CERTIFICATE-----"));
    }
}
