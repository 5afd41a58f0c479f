#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let target = mrdome_fuzz::target("outline").expect("a fuzz target of mrdome-fuzz");
    (target.run)(data);
});
