"""The real-time service: capture thread, processing loop, published state, the API, sd_notify, the dashboard."""
