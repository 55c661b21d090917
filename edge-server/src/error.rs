//! The edge service's error type.

/// Everything that can stop the edge service from starting or running.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A setting is missing, unreadable or out of range.
    #[error("config: {0}")]
    Config(String),
    /// Zenoh failed to declare something the service needs.
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        /// What was being declared.
        what: &'static str,
        /// Zenoh's error.
        #[source]
        source: zenoh::Error,
    },
    /// The session could not be configured or opened.
    #[error(transparent)]
    Net(#[from] wildfix_net::NetError),
    /// The demo's drone agent failed.
    #[error(transparent)]
    Agent(#[from] wildfix_agent::AgentError),
    /// The engine could not be built, or the map failed.
    #[error(transparent)]
    Engine(#[from] wildfix_engine::EngineError),
    /// A dataset could not be read, or a results file written.
    #[error(transparent)]
    Dataset(#[from] wildfix_dataset::DatasetError),
    /// A figure of the report could not be written.
    #[error(transparent)]
    Plot(#[from] wildfix_eval::PlotError),
}
