"""The depth study: pre-registration, practice admission, matched arms, gates, audits, report."""
