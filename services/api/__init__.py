"""The HTTP gateway: image sets in, joint estimates out."""
