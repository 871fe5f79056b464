//! The viewer's files are compiled in (`include_dir!`), which cargo does not track by itself.
fn main() {
    println!("cargo:rerun-if-changed=viewer");
}
