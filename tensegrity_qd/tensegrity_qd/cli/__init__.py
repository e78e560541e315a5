"""Command-line tools: report, rebuild, summary, repeatability_report."""
