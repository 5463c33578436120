#![no_main]
//! BOP19 results CSV.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(results) = posemble::io::results_csv::parse_results_csv("fuzz.csv", text) {
            let _ = posemble::io::results_csv::check_times(&results);
        }
    }
});
