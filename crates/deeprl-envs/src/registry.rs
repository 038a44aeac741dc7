//! (being written)

/// Facts about a registered environment (being written).
pub struct EnvInfo;

/// Lists registered environments (being written).
pub fn list_envs() -> Vec<EnvInfo> {
    Vec::new()
}

/// Makes an environment by id (being written).
pub fn make(id: &str) -> Result<Box<dyn deeprl_core::Env>, deeprl_core::CoreError> {
    Err(deeprl_core::CoreError::InvalidArgument(format!("unknown env {id}")))
}
