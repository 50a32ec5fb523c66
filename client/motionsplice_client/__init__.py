"""motionsplice client SDK."""
