"""Self-contained HTML report (inline SVG, no external resources) and long-form CSV tables."""
