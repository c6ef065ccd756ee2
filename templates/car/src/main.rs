//! `cargo run --release`: the car follows the circle for 20 s.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let flight = car_controller::fly(20.0, 8.0)?;
    println!(
        "car on a {} m circle at {} m/s: max error after 8 s {:.3} m, final error {:.3} m, {} of {} steps failed",
        car_controller::RADIUS,
        car_controller::SPEED,
        flight.max_error,
        flight.final_error,
        flight.failed_steps,
        flight.steps
    );
    Ok(())
}
