//! The specification of `vservo-control` (issue 5): one integration-test binary, one module per
//! part, shared proptest generators in `util`.

mod estimate;
mod jacobian;
mod law;
mod limits;
mod util;
