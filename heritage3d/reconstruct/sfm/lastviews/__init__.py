"""The last views: photos still unregistered after mapping are placed along a verified
pair (:mod:`.chain`) or registered again with relaxed thresholds (:mod:`.register`),
each new pose checked against the verified pairs (:mod:`.verified`)."""
