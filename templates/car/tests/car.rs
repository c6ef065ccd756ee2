//! The template's model gets the verification kestrel's own models get, and
//! its closed loop follows the circle.

use car_controller::models::car::{self, Car};
use kestrel::verify::{Checks, around_defaults};

#[test]
fn car_kernels_match_finite_differences_and_reject_bad_input() {
    let report = Checks { order_step: 0.4, ..Checks::new(car_controller::STEP) }
        .run::<Car, { car::NX }, { car::NU }, { car::NP }>(around_defaults::<Car, 4, 2, 1>);
    match report {
        Ok(report) => println!("{report}"),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn the_car_follows_the_circle() {
    let flight = car_controller::fly(20.0, 8.0).unwrap();
    println!("{flight:?}");
    assert_eq!(flight.failed_steps, 0);
    assert!(flight.max_error < 0.02, "max error after 8 s: {} m", flight.max_error);
}
