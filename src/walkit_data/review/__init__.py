"""Human review of trials: the corrections file (review.json), ELAN round trip and review page."""
