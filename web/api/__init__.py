"""The versioned JSON/image API (mounted at /api/v1) and the health routes."""
