//! Service tests: a real server on 127.0.0.1:0 and a tonic client.
