//! End-to-end tests live in `e2e/`: they build the real `replay`, `learner` and `actor`
//! binaries and run them through `deploy/local.sh`, talking over real iceoryx2 shared memory
//! and real gRPC on loopback.
