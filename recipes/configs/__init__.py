"""Each recipe's config: its YAML (values, comments) and its schema (:mod:`.schema`: types, ranges)."""
